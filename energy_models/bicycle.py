"""Human-powered vehicles: bicycle (2.59)/(2.60) and e-bike (2.61)/(2.62) powertrains.

Backward chain: road load (2.1)-(2.3) → wheel force F_w → chain drive with discrete gears →
rider power P_c = F_p v / η_t (2.59) at cadence ω_c = γ_t v / r_w (2.60) → metabolic power,
fatigue and W′ balance (:mod:`.cyclist`). The e-bike splits the demand between rider and motor,
F_c = u r_w F_p / (γ_t η_t l_c) (2.61) and P_m = (1 - u) v F_p / η_t (2.62), runs the motor
through the quadratic machine model (:mod:`.motor`, (2.36)/(2.37)) and the battery with SoC
(:mod:`.battery`, (2.38)-(2.41)).

Chain ratio: γ_t = sprocket teeth / chainring teeth (crank turns per wheel turn). Gears are
all chainring × sprocket combinations ordered from the easiest (largest γ_t) to the hardest.
Shift rule (cadence seeking): keep the gear while its cadence stays inside the preferred band
[ω_lo, ω_hi]; when it leaves the band shift to the nearest gear that brings it back (gear g is
admissible at speed v iff ω_lo ≤ γ_g v / r_w ≤ ω_hi). That is the speed-threshold law with
hysteresis of :func:`energy_models.drivetrain.select_gears`, with upshift speed of gear g
v = ω_hi r_w / γ_g and downshift speed to g v = ω_lo r_w / γ_g+1, reused as it is.

E-bike assistance (EU, Regulation 168/2013 art. 2(2)(h) and EN 15194): motor assistance only
while the rider pedals, maximum continuous rated power 250 W, progressively reduced and cut
off at 25 km/h. Modelled as a cap on the motor's mechanical power P_m ≤ P_rated f(v) with a
linear fade f from ``ebike.fade_start_speed_mps`` to zero at ``ebike.cutoff_speed_mps``, and
P_m = 0 when the rider's share is zero or the rider is not pedalling. ``ebike.eu_pedelec``
enforces the EU numbers in the config; set it false for an s-pedelec (L1e-B: 4 kW, 45 km/h).

- Pedal assist (pedelec): u constant by design (``ebike.rider_share``); with the cap active
  the rider supplies the rest of the demand.
- Power on demand: u chosen per interval from ``ebike.rider_share_levels`` by an
  energy-management rule: ``metabolic`` minimises J(u) = P_h(u) + ζ P_el(u) (rider metabolic
  power plus equivalence-weighted electric motor power, ζ = ``ebike.equivalence_factor``);
  ``fatigue`` takes the least assistance that keeps the rider below ``fatigue_power_fraction``
  × CP (no W′ spent), else the most. Both are instantaneous rules: no state beyond SoC.
- SoC window: an interval that starts below ``battery.soc_min`` gets no assistance.

Measured inputs: ``cyclist_power_w`` (power meter) and ``cadence_radps`` replace the backward
estimate of the rider; on an e-bike the motor then follows the assist law from the measured
rider power, P_m = (1 - u)/u P_c (capped). ``battery_power_w`` overrides the terminal power.
A measured cadence of zero also sets the bicycle's backward estimate to zero (coasting,
:func:`coasting`), kept as ``cyclist_power_estimated_w``.
"""
from dataclasses import dataclass, fields
import math

import numpy as np

from . import battery as _battery
from . import cyclist as _cyclist
from . import ebike_kernel as _ek
from . import motor as _motor
from .battery_kernel import N_BATTERY
from .drivetrain import select_gears
from .elementwise import as_values, ops
from .interval_kernel import call_interval, call_rows, Layout, road_config, select_kernel
from .step_vectors import StepSpec
from .params import BOOL, ConfigError, FLOAT, FLOAT_LIST, Param, STR
from .vehicle import _common, _source, Powertrain, PowertrainState, SOURCE_MEASURED_POWER

KMH = 1.0 / 3.6
RPM = _cyclist.RPM

PARAMETERS = (
    Param('bicycle.crank_length_m', FLOAT, 0.1725, 'm', 0.08, 0.25, 'crank arm length l_c'),
    Param('bicycle.altitude_lag_s', FLOAT, 3.0, 's', -10.0, 30.0,
          'recorded rides: lag of the recorder\'s barometric altitude behind the road (the '
          'altitude is read this much later); fit ride fits it'),
    Param('bicycle.chainrings_teeth', FLOAT_LIST, [50.0, 34.0], '-', 10.0, 80.0,
          'chainring teeth (one value for a single ring)', min_len=1, max_len=3),
    Param('bicycle.sprockets_teeth', FLOAT_LIST,
          [11.0, 12.0, 13.0, 14.0, 15.0, 17.0, 19.0, 21.0, 23.0, 25.0, 28.0], '-', 9.0, 60.0,
          'rear sprocket teeth (one value for a single speed)', min_len=1, max_len=14),
    Param('bicycle.cadence_low_radps', FLOAT, 75 * RPM, 'rad/s', 2.0, 15.0,
          'lower end of the preferred cadence band ω_lo: shift down below it'),
    Param('bicycle.cadence_high_radps', FLOAT, 95 * RPM, 'rad/s', 3.0, 20.0,
          'upper end of the preferred cadence band ω_hi: shift up above it'),
    Param('ebike.mode', STR, 'pedal_assist', choices=('pedal_assist', 'on_demand'),
          description='pedelec with a constant rider share u, or power on demand (u by EMS)'),
    Param('ebike.rider_share', FLOAT, 0.5, '-', 0.05, 1.0,
          'u of (2.61)/(2.62) for pedal assist: rider share of the demand (0.5 = 100 % assist)',
          runtime=True),
    Param('ebike.rider_share_levels', FLOAT_LIST, [1.0, 0.8, 0.65, 0.5, 0.4], '-', 0.0, 1.0,
          'discrete rider shares u the EMS chooses from (on_demand); 1 = no assistance',
          min_len=1, max_len=10),
    Param('ebike.max_assist_power_w', FLOAT, 250.0, 'W', 10.0, 10000.0,
          'maximum motor mechanical power (EU pedelec: 250 W continuous rated)'),
    Param('ebike.fade_start_speed_mps', FLOAT, 23 * KMH, 'm/s', 0.0, 30.0,
          'assistance starts fading linearly above this speed'),
    Param('ebike.cutoff_speed_mps', FLOAT, 25 * KMH, 'm/s', 0.5, 30.0,
          'assistance is zero at and above this speed (EU pedelec: 25 km/h)'),
    Param('ebike.require_pedalling', BOOL, True,
          description='no assistance when the rider does not pedal (EU pedelec)'),
    Param('ebike.eu_pedelec', BOOL, True,
          description='enforce the EU pedelec limits (250 W, 25 km/h, pedalling); false for '
                      'an s-pedelec'),
    Param('ebike.motor_position', STR, 'mid', choices=('mid', 'hub'),
          description='mid drive (motor speed = motor.gear_ratio × cadence) or hub motor '
                      '(motor.gear_ratio × wheel speed)'),
    Param('ebike.ems_objective', STR, 'metabolic', choices=('metabolic', 'fatigue'),
          description='power-on-demand rule: minimise P_h + ζ P_el, or keep the rider '
                      'below a fraction of CP'),
    Param('ebike.equivalence_factor', FLOAT, 3.0, '-', 0.0, 100.0,
          'ζ: metabolic joules one electric joule is worth in the EMS cost', runtime=True),
    Param('ebike.fatigue_power_fraction', FLOAT, 0.8, '-', 0.1, 1.5,
          'fatigue rule: keep the rider power below this fraction of CP', runtime=True),
)


def check_bicycle(values):
    """Cross-parameter rules of the bicycle and e-bike (used by the config validator)."""
    kind = values['vehicle.powertrain']
    if kind not in ('bicycle', 'ebike'):
        return
    lo, hi = values['bicycle.cadence_low_radps'], values['bicycle.cadence_high_radps']
    if not lo < hi:
        raise ConfigError(f'bicycle.cadence_low_radps = {lo:g} must be below '
                          f'bicycle.cadence_high_radps = {hi:g}')
    if kind != 'ebike':
        return
    f0, f1 = values['ebike.fade_start_speed_mps'], values['ebike.cutoff_speed_mps']
    if f0 > f1:
        raise ConfigError(f'ebike.fade_start_speed_mps = {f0:g} must not exceed '
                          f'ebike.cutoff_speed_mps = {f1:g}')
    if values['ebike.eu_pedelec']:
        bad = []
        if values['ebike.max_assist_power_w'] > 250.0:
            bad.append(f"ebike.max_assist_power_w = {values['ebike.max_assist_power_w']:g} > 250")
        if f1 > 25 * KMH + 1e-9:
            bad.append(f'ebike.cutoff_speed_mps = {f1:g} > 6.944 (25 km/h)')
        if not values['ebike.require_pedalling']:
            bad.append('ebike.require_pedalling = false')
        if bad:
            raise ConfigError('EU pedelec limits violated: ' + '; '.join(bad)
                              + ' (set ebike.eu_pedelec: false for an s-pedelec)')


def chain_ratios(chainrings, sprockets):
    """All γ_t = sprocket/chainring, easiest (largest) first: the gears of the bicycle."""
    g = np.array([s / c for c in chainrings for s in sprockets], dtype=float)
    return np.sort(g)[::-1]


def coasting(power_w, cadence_radps):
    """Rider power [W] with zero where a recorded cadence says the cranks stand still.

    A measured cadence ω_c = 0 (cadence sensor or power meter) means the rider coasts: no
    crank power whatever the speed and slope ask (the brakes or the air take the rest);
    NaN (no reading) leaves the backward estimate (2.59) unchanged.
    """
    if cadence_radps is None:
        return power_w
    xp = ops(power_w, cadence_radps)
    return xp.where(xp.isfinite(cadence_radps) & (cadence_radps <= 0.0), 0.0, power_w)


def cadence_shift_speeds(ratios, wheel_radius_m, cadence_low, cadence_high):
    """(upshift, downshift) speeds [m/s] of the cadence-band rule for :func:`select_gears`.

    Upshift from g at ω_hi r_w/γ_g; downshift from g+1 at ω_lo r_w/γ_g+1.
    """
    up = cadence_high * wheel_radius_m / ratios[:-1]
    down = cadence_low * wheel_radius_m / ratios[1:]
    return up, np.minimum(down, up)


def assist_fade(speed_mps, fade_start_mps, cutoff_mps):
    """Assistance factor f(v) in [0, 1]: 1 below fade start, linear to 0 at the cut-off."""
    xp = ops(speed_mps)
    v = as_values(speed_mps, xp)
    if cutoff_mps <= fade_start_mps:
        return xp.where(v < cutoff_mps, 1.0, 0.0)
    return xp.clip((cutoff_mps - v) / (cutoff_mps - fade_start_mps), 0.0, 1.0)


@dataclass(frozen=True)
class CyclistState(PowertrainState):
    """Powertrain state plus the rider: fatigue ξ_h (0..1), the W′ balances and D_CP sums."""

    fatigue: float = 0.0
    wbal_differential_j: float = float('nan')
    wbal_integral_j: float = float('nan')
    wbal_bartram_j: float = float('nan')
    sub_cp_work_j: float = 0.0
    sub_cp_time_s: float = 0.0
    w_prime_balance_j: float = float('nan')   # the one of cyclist.wbal_model (for nodes)

    def rider(self):
        """The rider part as the dict :meth:`Cyclist.evaluate` takes."""
        d = self.__dict__
        return {k: d[k] for k in _RIDER_KEYS}


_RIDER_KEYS = ('fatigue', 'wbal_differential_j', 'wbal_integral_j', 'wbal_bartram_j',
               'sub_cp_work_j', 'sub_cp_time_s')
_WBAL_STATE_KEYS = _RIDER_KEYS[1:4]     # the W′ balances of the three models


class Bicycle(Powertrain):
    """Bicycle: road load → chain drive (2.59)/(2.60) → rider (2.63)-(2.66)."""

    kind = 'bicycle'

    def __init__(self, cfg):
        super().__init__(cfg)
        self.cyclist = _cyclist.Cyclist.from_config(cfg)
        self._wbal_key = 'wbal_' + self.cyclist.wbal_model + '_j'
        # the W′ balance models evaluated (outputs w_prime_balance_<model>_j, state
        # wbal_<model>_j): the configured one; set to cyclist.WBAL_MODELS for all three
        self.wbal_models = (self.cyclist.wbal_model,)
        self.crank_length_m = cfg['bicycle.crank_length_m']
        self.gear_ratios = chain_ratios(cfg['bicycle.chainrings_teeth'],
                                        cfg['bicycle.sprockets_teeth'])
        self.cadence_low = cfg['bicycle.cadence_low_radps']
        self.cadence_high = cfg['bicycle.cadence_high_radps']
        self.upshift_mps, self.downshift_mps = cadence_shift_speeds(
            self.gear_ratios, self.wheel_radius_m, self.cadence_low, self.cadence_high)
        # the same as tuples of floats, for the one-interval (float) path
        self._gears_t = tuple(self.gear_ratios.tolist()), tuple(self.upshift_mps.tolist()), \
            tuple(self.downshift_mps.tolist())
        _ek.warm_up()          # Numba's one-time cost (compile or cache load) now, not later

    def initial_state(self):
        """Rested rider (configured initial fatigue), easiest gear, configured SoC if any."""
        rider = self._tracked(self.cyclist.initial_state(self.cfg['cyclist.fatigue_init']))
        soc = self.cfg['battery.soc_init'] if self.has_battery else float('nan')
        return self._with_rider(CyclistState(soc=soc, engine_on=False), rider)

    def _with_rider(self, state, rider, **changes):
        """``state`` with the rider part ``rider`` (and ``changes``) applied, in one copy."""
        if not isinstance(state, CyclistState):
            state = CyclistState(**{f.name: getattr(state, f.name)
                                    for f in fields(PowertrainState)})
        chosen = rider[self._wbal_key]
        if not math.isfinite(chosen):
            chosen = rider[self._wbal_key] = self.cyclist.w_prime_j
        changes['w_prime_balance_j'] = chosen
        return state.evolve(rider, **changes)

    def _tracked(self, rider):
        """``rider`` with NaN for the W′ balances not evaluated (not tracked)."""
        for model in _cyclist.WBAL_MODELS:
            if model not in self.wbal_models and model != self.cyclist.wbal_model:
                rider['wbal_' + model + '_j'] = math.nan
        return rider

    def _rider_state(self, state):
        if not isinstance(state, CyclistState):
            return self.cyclist.initial_state(self.cfg['cyclist.fatigue_init'])
        rider = state.rider()
        for k in _WBAL_STATE_KEYS:
            if not math.isfinite(rider[k]):      # not tracked so far: rested
                rider[k] = self.cyclist.w_prime_j
        return rider

    def rest(self, state, duration_s):
        """State after a pause of ``duration_s`` at rest: the rider recovers (2.65)."""
        return self._with_rider(state, self.cyclist.rest(self._rider_state(state), duration_s,
                                                         self.wbal_models))

    def gears(self, speed_mps, gear0):
        """(γ_t per interval, gear index per interval, last gear) of the cadence-seeking rule."""
        if ops(speed_mps) is not np:
            ratios, up, down = self._gears_t
            g, last = select_gears(speed_mps, up, down, gear0)
            return ratios[g], g, last
        g, last = select_gears(speed_mps, self.upshift_mps, self.downshift_mps, gear0)
        return self.gear_ratios[g], g, last

    def _demand(self, iv, state):
        f_w, out = _common(iv, self.road)
        v = iv.speed_mps
        xp = ops(f_w)
        traction = (v > 0) & (f_w > 0)
        p_dem = xp.where(traction, f_w * v / self.efficiency, 0.0)      # F_p v / η_t (2.59)
        gamma, gears, last_gear = self.gears(v, min(int(state.gear), len(self.gear_ratios) - 1))
        omega_gear = gamma * v / self.wheel_radius_m                       # (2.60)
        out.update(gear=gears, chain_ratio=gamma,
                   friction_brake_power_w=xp.where(f_w < 0, -f_w * v, 0.0))
        return f_w, p_dem, omega_gear, last_gear, out

    def _measured_rider(self, iv, p_est, omega_gear):
        p_m = iv.measured.get('cyclist_power_w')
        w_m = iv.measured.get('cadence_radps')
        xp = ops(p_est)
        source = _source(xp, len(iv))
        p_c = p_est
        if p_m is not None:
            use = xp.isfinite(p_m)
            p_c = xp.where(use, xp.maximum(xp.where(use, p_m, 0.0), 0.0), p_est)
            source = xp.where(use, SOURCE_MEASURED_POWER, source)
        omega = xp.where(p_c > 0, omega_gear, 0.0)
        if w_m is not None:
            use = xp.isfinite(w_m) & (w_m >= 0)
            omega = xp.where(use, xp.where(use, w_m, 0.0), omega)
        return p_c, omega, source

    def _rider_outputs(self, out, p_c, omega, dt, state):
        rider, new = self.cyclist.evaluate(p_c, omega, dt, self._rider_state(state),
                                           self.wbal_models)
        out.update(rider)
        return new

    # -- the chain as one kernel call (energy_models.ebike_kernel)

    fused = True        # without measured inputs, the chain runs in ebike_kernel.cycle_step

    def _can_fuse(self):
        """Whether :mod:`energy_models.ebike_kernel` covers this configuration."""
        return True

    def _fused(self, iv, state):
        """The kernel's (function, compiled) for ``iv``, or None for the element-wise chain.

        One interval (floats): :func:`~energy_models.ebike_kernel.cycle_step`, compiled when
        Numba is available, else the same function in Python. Arrays: the compiled loop
        :func:`~energy_models.ebike_kernel.cycle_rows`, else None (the element-wise chain
        on numpy arrays does the batch without Numba). Measured inputs, wind or curvature
        profiles and other state classes take the element-wise chain
        (:func:`~energy_models.interval_kernel.select_kernel`).
        """
        return select_kernel(self, _ek, iv, state, CyclistState, self._can_fuse())

    def _kernel_config(self):
        """The configuration vector ``ebike_kernel.C_*`` (road, chain drive and rider)."""
        ek, road, c = _ek, self.road, self.cyclist
        cf = np.zeros(ek.N_CONFIG)
        road_config(cf, ek, road, self.wheel_radius_m, self.efficiency)
        cf[ek.C_EREF], cf[ek.C_ESLOPE], cf[ek.C_WREF] = c.e_ref, c.e_slope, c.omega_ref
        cf[ek.C_REST], cf[ek.C_K0], cf[ek.C_O2] = c.rest_power_w, c.k0, c.o2_energy_jpl
        cf[ek.C_CP], cf[ek.C_WP], cf[ek.C_PMAX] = c.cp_w, c.w_prime_j, c.p_max_w
        cf[ek.C_LC] = c.crank_length_m
        cf[ek.C_POWER_BASIS] = c.fatigue_basis == 'power'
        cf[ek.C_SKIBA], cf[ek.C_KREC] = c.recovery_model == 'skiba', c.recovery_rate_per_s
        cf[ek.C_WBAL] = _cyclist.WBAL_MODELS.index(c.wbal_model)
        for m, model in enumerate(_cyclist.WBAL_MODELS):
            cf[ek.C_TRACK_D + m] = model in self.wbal_models
        return cf

    def _kernel_tables(self):
        """The kernel's share levels and battery arguments (none for the bicycle)."""
        one = np.ones(1)
        return one, np.zeros(N_BATTERY), one, one, one, one

    def _output_ids(self):
        """The kernel outputs (``ebike_kernel.O_*``) this chain publishes, in its order."""
        ek = _ek
        ids = list(range(ek.O_CSRC + 1))
        if self.kind == 'ebike':
            ids += ek.E_BIKE_OUTPUTS
        ids += range(ek.O_PC, ek.O_EXH + 1)
        ids += [o for o, model in zip(ek.WBAL_OUTPUTS, _cyclist.WBAL_MODELS)
                if model == self.cyclist.wbal_model or model in self.wbal_models]
        return ids + [ek.O_WB, ek.O_DEPL]

    def _fused_constants(self):
        """What the kernel calls pass unchanged from one interval to the next.

        (tracked W′ balance models, rider, kernel arguments between the interval and the
        state, the output :class:`~energy_models.interval_kernel.Layout`, the state index of
        the published W′ balance, the arguments as lists): rebuilt when the tracked W′
        balance models or the rider change.
        """
        fc = self.__dict__.get('_fc')
        if fc is None or fc[0] is not self.wbal_models or fc[1] is not self.cyclist:
            ek = _ek
            ids = self._output_ids()
            pos = np.full(ek.N_OUT, ek.N_OUT, dtype=np.int64)
            pos[ids] = np.arange(len(ids))
            ratios, up, down = (np.ascontiguousarray(x, dtype=float) for x in (
                self.gear_ratios, self.upshift_mps, self.downshift_mps))
            args = (self._kernel_config(), up, down, ratios) + self._kernel_tables() + (pos,)
            layout = Layout(ek, (ek.OUTPUTS[i] for i in ids),
                            (k for k, i in enumerate(ids) if i in ek.FLAGS),
                            (k for k, i in enumerate(ids) if i in ek.INTS), ek.N_OUT + 1)
            wbal = ek.S_WBD + _cyclist.WBAL_MODELS.index(self.cyclist.wbal_model)
            fc = self._fc = (self.wbal_models, self.cyclist, args, layout, wbal,
                             [a.tolist() for a in args])
        return fc

    def _state_vector(self, state):
        """``ebike_kernel.S_*`` of a :class:`CyclistState`."""
        return [float(state.soc), state.fatigue, state.wbal_differential_j,
                state.wbal_integral_j, state.wbal_bartram_j, state.sub_cp_work_j,
                state.sub_cp_time_s]

    def _new_state(self, state, s, gear, wbal):
        """``state`` after the kernel: its state vector ``s`` (a list) and the gear."""
        new = object.__new__(CyclistState)
        d = new.__dict__
        d.update(state.__dict__)
        d['gear'] = gear
        if self.has_battery:
            d['soc'] = s[0]
        d['fatigue'], d['wbal_differential_j'], d['wbal_integral_j'], d['wbal_bartram_j'], \
            d['sub_cp_work_j'], d['sub_cp_time_s'] = s[1:]
        d['w_prime_balance_j'] = s[wbal]
        return new

    def _run_step(self, fn, compiled, iv, state):
        """One interval by ``ebike_kernel.cycle_step`` (``fn``): outputs as floats, state.

        Compiled, the state vector stays in the buffer between calls: it is loaded only when
        ``state`` is not the one the previous compiled call returned.
        """
        _, _, args, layout, wbal, args_l = self._fused_constants()
        held = compiled and state is self.__dict__.get('_last')
        out, gear, s = call_interval(self, fn, compiled, layout, iv, state.gear, args, args_l,
                                     None if held else self._state_vector(state))
        new = self._new_state(state, s, gear, wbal)
        self._last = new if compiled else None
        return out, new

    def _online_key(self):
        """What the online vectors are built from, or None when the fused step is not used."""
        if not (self.fused and self._can_fuse()) or _ek.compiled(_ek.KERNELS[0]) is None:
            return None
        return self._fused_constants()

    def _online_spec(self):
        """The :class:`~energy_models.step_vectors.StepSpec` of ``ebike_kernel.cycle_online``."""
        fn = _ek.compiled(_ek.ONLINE)
        if fn is None:
            return None
        fc = self._fused_constants()
        layout = fc[3]
        return StepSpec(fn, fc[2], layout.OUTPUTS, layout.FLAGS, layout.INTS, _ek.N_INTERVAL,
                        layout.N_OUT, _ek.N_STATE, key=fc, state_cls=CyclistState,
                        packed=_ek.compiled(_ek.PACKED), layout=_ek.PACKED_LAYOUT)

    def _online_load(self, vec, state):
        """The gear and the state vector of ``state`` into ``vec``; the base state."""
        vec.ivec[_ek.J_GEAR] = state.gear
        vec.st[:] = self._state_vector(state)
        return state

    def _online_state(self, vec, base):
        """The state the vectors hold (``base`` with the state vector and the gear)."""
        return self._new_state(base, vec.st.tolist(), int(vec.ivec[_ek.J_GEAR]),
                               self._fused_constants()[4])

    def _run_rows(self, fn, iv, state):
        """The batch's intervals by the compiled ``ebike_kernel.cycle_rows`` (``fn``)."""
        _, _, args, layout, wbal, _ = self._fused_constants()
        st = np.array(self._state_vector(state))
        out, last = call_rows(fn, layout, iv, min(int(state.gear), len(self.gear_ratios) - 1),
                              args, st)
        return out, self._new_state(state, st.tolist(), int(last), wbal)

    def _run_kernel(self, iv, state):
        """(outputs, state) by the kernel, or None when the element-wise chain runs."""
        got = self._fused(iv, state)
        if got is None:
            return None
        fn, compiled = got
        if iv.speed_mps.__class__ is float:
            return self._run_step(fn, compiled, iv, state)
        return self._run_rows(fn, iv, state)

    def run(self, iv, state):
        """Backward chain (bicycle: :meth:`_chain`, e-bike: :meth:`Ebike._chain`).

        Without measured inputs the chain runs as one kernel call (:meth:`_run_kernel`).
        """
        got = self._run_kernel(iv, state)
        return got if got is not None else self._chain(iv, state)

    def _chain(self, iv, state):
        """Backward bicycle chain; a power meter (and cadence) replaces the rider estimate."""
        f_w, p_dem, omega_gear, last_gear, out = self._demand(iv, state)
        p_dem = coasting(p_dem, iv.measured.get('cadence_radps'))
        p_c, omega, source = self._measured_rider(iv, p_dem, omega_gear)
        out['cyclist_power_estimated_w'] = p_dem
        out['cyclist_source'] = source
        new = self._rider_outputs(out, p_c, omega, iv.dt_s, state)
        return out, self._with_rider(state, new, gear=last_gear)


class Ebike(Bicycle):
    """Pedelec / power-on-demand e-bike: rider + motor (2.61)/(2.62).

    The motor (2.36) and the battery with its SoC (2.41) take the motor's share.
    """

    kind = 'ebike'

    def __init__(self, cfg):
        super().__init__(cfg)
        self.motor = _motor.QuadraticMotor.from_config(cfg)
        self.battery = _battery.Battery.from_config(cfg)
        self.motor_ratio = cfg['motor.gear_ratio']
        self.aux_power_w = cfg['electrical.aux_power_w']
        s = cfg.section('ebike')
        self.mode = s['mode']
        self.rider_share = s['rider_share']
        levels = sorted(set(s['rider_share_levels']), reverse=True)   # least assistance first
        if s['require_pedalling']:
            levels = [u for u in levels if u > 0] or [1.0]
        self.levels = np.array(levels, dtype=float)
        self._levels_t = tuple(float(u) for u in levels)
        self.max_assist_w = s['max_assist_power_w']
        self.fade_start = s['fade_start_speed_mps']
        self.cutoff = s['cutoff_speed_mps']
        self.require_pedalling = s['require_pedalling']
        self.motor_position = s['motor_position']
        self.objective = s['ems_objective']
        self.zeta = s['equivalence_factor']
        self.fatigue_fraction = s['fatigue_power_fraction']

    @property
    def has_battery(self):
        """An e-bike has a traction battery."""
        return True

    def assist_limit(self, speed_mps):
        """Maximum motor mechanical power [W] at each speed: P_rated × fade(v) (EU limits)."""
        return self.max_assist_w * assist_fade(speed_mps, self.fade_start, self.cutoff)

    def motor_speed(self, speed_mps, cadence_radps):
        """Motor speed ω_m [rad/s]: mid drive from cadence, hub motor from wheel speed."""
        base = cadence_radps if self.motor_position == 'mid' else \
            as_values(speed_mps, ops(speed_mps)) / self.wheel_radius_m
        return self.motor_ratio * base

    def _motor_limits(self, p_req, v, omega_m, xp):
        """Motor mechanical power after the speed/power cap and the torque envelope (2.37).

        ``xp``: the namespace of the values (:func:`ops`).
        """
        cap = xp.minimum(p_req, self.assist_limit(v))
        t_max = self.motor.max_torque(omega_m)
        t_req = xp.where(omega_m > 0, cap / xp.where(omega_m > 0, omega_m, 1.0), 0.0)
        t = xp.minimum(t_req, t_max)
        p = xp.where(omega_m > 0, t * omega_m, 0.0)
        return p, t, (t < t_req), cap < p_req

    def _electric(self, torque, omega_m, xp=None):
        on = torque > 0
        return (xp or ops(torque)).where(on, self.motor.electric_power(torque, omega_m), 0.0)

    def _split(self, u, p_dem, v, omega_gear, active, xp=None):
        """Motor and rider power for rider share u (2.61)/(2.62) within the limits.

        ``xp``: the namespace of the values when the caller has it (:func:`ops`).
        """
        if xp is None:
            xp = ops(p_dem, u)
        omega_m = self.motor_speed(v, omega_gear)
        p_req = xp.where(active & (u < 1.0), (1.0 - u) * p_dem, 0.0)
        if self.require_pedalling:
            p_req = xp.where(u > 0, p_req, 0.0)
        p_m, t_m, t_clip, capped = self._motor_limits(p_req, v, omega_m, xp)
        return p_m, p_dem - p_m, t_m, omega_m, t_clip, capped

    def assist_power(self, rider_power_w, speed_mps, cadence_radps=None):
        """Motor mechanical power the pedelec law adds to a rider power (forward use).

        P_m = (1 - u)/u P_c within the EU cap and fade; used by the cycling profile model.
        """
        p = np.maximum(np.asarray(rider_power_w, dtype=float), 0.0)
        v = np.asarray(speed_mps, dtype=float)
        u = self.rider_share
        w = (np.full(np.shape(v), self.cyclist.omega_ref) if cadence_radps is None
             else np.asarray(cadence_radps, dtype=float))
        omega_m = self.motor_speed(v, w)
        p_m, _, _, _ = self._motor_limits((1.0 - u) / u * p, v, omega_m, np)
        return np.where(p > 0, p_m, 0.0)

    def _choose_levels(self, p_dem, v, omega_gear, active):
        """Rider share per interval: constant (pedal assist) or by the EMS rule (on demand).

        On demand, one pass over the levels (least assistance first): ``metabolic`` keeps the
        level of least cost P_h + ζ P_el (the first of equal ones), ``fatigue`` the first
        level whose rider power stays below the fraction of CP, else the last (most assist).
        """
        xp = ops(p_dem)
        if self.mode == 'pedal_assist':
            return self.rider_share if xp is not np else np.full(len(p_dem), self.rider_share)
        levels = self._levels_t
        chosen = levels[0] if self.objective == 'metabolic' else levels[-1]
        best, found = np.inf, False
        for u in levels:
            p_m, p_c, t_m, omega_m, _, _ = self._split(u, p_dem, v, omega_gear, active, xp)
            if self.objective == 'metabolic':
                omega_c = xp.where(p_c > 0, omega_gear, 0.0)
                cost = (self.cyclist.metabolic_power(p_c, omega_c)
                        + self.zeta * self._electric(t_m, omega_m, xp))
                better = cost < best
                chosen = xp.where(better, u, chosen)
                best = xp.where(better, cost, best)
            else:
                ok = p_c <= self.fatigue_fraction * self.cyclist.cp_w
                chosen = xp.where(ok & xp.logical_not(found), u, chosen)
                found = found | ok
        return chosen

    def _assist(self, iv, p_dem, omega_gear, soc_start, measured_rider, xp):
        v = iv.speed_mps
        active = (v > 0) & (p_dem > 0) & (soc_start >= self.battery.soc_min)
        u = self._choose_levels(p_dem, v, omega_gear, active)
        if measured_rider is None:
            p_m, p_c, t_m, omega_m, t_clip, capped = self._split(u, p_dem, v, omega_gear, active,
                                                                 xp)
        else:
            p_c_meas, has = measured_rider
            omega_m = self.motor_speed(v, omega_gear)
            ok = (v > 0) & (soc_start >= self.battery.soc_min)
            law = xp.where(u > 0, (1.0 - u) / xp.where(u > 0, u, 1.0) * p_c_meas, p_dem)
            req = xp.where(has, xp.where(ok & (p_c_meas > 0), law, 0.0),
                           xp.where(active & (u < 1.0), (1.0 - u) * p_dem, 0.0))
            if self.require_pedalling:
                req = xp.where(u > 0, req, 0.0)
            p_m, t_m, t_clip, capped = self._motor_limits(req, v, omega_m, xp)
            p_c = xp.where(has, p_c_meas, p_dem - p_m)
        return u, p_m, p_c, t_m, omega_m, t_clip, capped

    def _can_fuse(self):
        """The kernel's motor is the single-mode quadratic model (2.36)."""
        return not self.motor.partial_k

    def _kernel_config(self):
        """The configuration vector ``ebike_kernel.C_*`` with the e-bike's part."""
        ek, m, b = _ek, self.motor, self.battery
        cf = super()._kernel_config()
        cf[ek.C_EBIKE] = 1.0
        cf[ek.C_ON_DEMAND] = self.mode == 'on_demand'
        cf[ek.C_FATIGUE_RULE] = self.objective == 'fatigue'
        cf[ek.C_SHARE], cf[ek.C_MAXW] = self.rider_share, self.max_assist_w
        cf[ek.C_FADE0], cf[ek.C_CUT] = self.fade_start, self.cutoff
        cf[ek.C_PEDAL], cf[ek.C_HUB] = self.require_pedalling, self.motor_position == 'hub'
        cf[ek.C_ZETA], cf[ek.C_FFRAC] = self.zeta, self.fatigue_fraction
        cf[ek.C_MRATIO], cf[ek.C_PEAK], cf[ek.C_BASE] = (self.motor_ratio, m.peak_torque_nm,
                                                         m.base_speed_radps)
        cf[ek.C_KM0:ek.C_KM6 + 1] = m.k
        cf[ek.C_AUX], cf[ek.C_CAP] = self.aux_power_w, b.capacity_c
        cf[ek.C_SOCMIN], cf[ek.C_SOCMAX] = b.soc_min, b.soc_max
        return cf

    def _kernel_tables(self):
        """The share levels and the battery's ``kernel_args``."""
        return (np.array(self._levels_t, dtype=float),) + tuple(self.battery.kernel_args())

    def _chain(self, iv, state):
        """Backward e-bike chain: demand split by u, motor (2.36), battery with SoC (2.41)."""
        f_w, p_dem, omega_gear, last_gear, out = self._demand(iv, state)
        xp = ops(f_w)
        w_m = iv.measured.get('cadence_radps')
        if w_m is not None:          # a cadence sensor also gives the mid-drive motor speed
            use = xp.isfinite(w_m) & (w_m > 0)
            omega_gear = xp.where(use, xp.where(use, w_m, 0.0), omega_gear)
        p_meas = iv.measured.get('cyclist_power_w')
        measured_rider = None
        if p_meas is not None and xp.any(xp.isfinite(p_meas)):
            has = xp.isfinite(p_meas)
            measured_rider = (xp.where(has, xp.maximum(xp.where(has, p_meas, 0.0), 0.0), 0.0),
                              has)
        soc0 = float(state.soc)
        n = len(iv)
        res = self._assist(iv, p_dem, omega_gear, soc0 if xp is not np else np.full(n, soc0),
                           measured_rider, xp)
        p_el = self._electric(res[3], res[4], xp)
        p_l = p_el + self.aux_power_w
        bo, soc = self.battery.simulate(p_l, iv.dt_s, soc0)
        low = bo['soc_start'] < self.battery.soc_min
        if xp.any(low):             # SoC left the window: no assistance from there on
            res = self._assist(iv, p_dem, omega_gear, bo['soc_start'], measured_rider, xp)
            p_el = self._electric(res[3], res[4], xp)
            p_l = p_el + self.aux_power_w
            bo, soc = self.battery.simulate(p_l, iv.dt_s, soc0)
        u, p_m, p_c, t_m, omega_m, t_clip, capped = res
        p_c_est = p_c
        if measured_rider is not None:       # the estimate stays independent of the meter
            p_c_est = self._assist(iv, p_dem, omega_gear, bo['soc_start'], None, xp)[2]
        source = _source(xp, n)
        p_bat = iv.measured.get('battery_power_w')
        if p_bat is not None:
            use = xp.isfinite(p_bat)
            if xp.any(use):
                bo, soc = self.battery.simulate(xp.where(use, p_bat, p_l), iv.dt_s, soc0)
                source = xp.where(use, SOURCE_MEASURED_POWER, source)
        rider_source = _source(xp, n)
        if measured_rider is not None:
            rider_source = xp.where(measured_rider[1], SOURCE_MEASURED_POWER, rider_source)
        omega_c = xp.where(p_c > 0, omega_gear, 0.0)
        if w_m is not None:
            use = xp.isfinite(w_m) & (w_m >= 0)
            omega_c = xp.where(use, xp.where(use, w_m, 0.0), omega_c)
        out.update(cyclist_power_estimated_w=p_c_est, cyclist_source=rider_source,
                   rider_share=u, motor_mech_power_w=p_m, motor_torque_nm=t_m,
                   motor_speed_radps=xp.where(p_m > 0, omega_m, 0.0), motor_power_w=p_el,
                   motor_torque_clipped=t_clip, assist_capped=capped,
                   motor_source=source, **bo)
        new = self._rider_outputs(out, p_c, omega_c, iv.dt_s, state)
        return out, self._with_rider(state, new, gear=last_gear, soc=soc)
