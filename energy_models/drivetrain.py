"""Transmission: discrete gearbox, smooth shift law and the torque/speed links.

(2.17)/(2.18) gear selection, (2.19)/(2.20) engine torque and speed, (2.31)/(2.32) the
single-ratio EV reductor (the same relations with γ_m). Units: N, N·m, rad/s, m, m/s.
"""
from bisect import bisect_right as _bisect
from dataclasses import dataclass

import numpy as np

from .elementwise import as_values, ops
from .jit import jitable
from .params import BOOL, ConfigError, FLOAT, FLOAT_LIST, Param, REQUIRED, STR

PARAMETERS = (
    Param('vehicle.wheel_radius_m', FLOAT, 0.31, 'm', 0.1, 1.5, 'dynamic wheel radius r_w'),
    Param('vehicle.drivetrain_efficiency', FLOAT, 0.92, '-', 0.3, 1.0,
          'transmission efficiency η_t (2.19), divides in traction, multiplies in braking'),
    Param('gearbox.ratios', FLOAT_LIST, REQUIRED, '-', 0.2, 30.0,
          'gear ratios of the gearbox, first to last (without the final drive)',
          required_for=('icev',), fallback=[1.0], min_len=1, max_len=20),
    Param('gearbox.final_drive', FLOAT, REQUIRED, '-', 0.5, 30.0,
          'final drive (axle) ratio; overall γ_e,g = ratio_g × final_drive',
          required_for=('icev',), fallback=1.0),
    Param('gearbox.upshift_speeds_mps', FLOAT_LIST, [], 'm/s', 0.0, 100.0,
          'vehicle speed v_sh,g at which gear g shifts up to g+1 (one fewer than ratios)',
          max_len=19),
    Param('gearbox.downshift_speeds_mps', FLOAT_LIST, [], 'm/s', 0.0, 100.0,
          'speed at which gear g+1 shifts down to g (each ≤ its upshift speed); empty = '
          'same as upshift (no hysteresis)', max_len=19),
    Param('gearbox.shift_law', STR, 'discrete', choices=('discrete', 'smooth'),
          description='discrete gears, or the smooth ratio law (2.18) for analytic work'),
    Param('gearbox.smooth_sharpness_spm', FLOAT, 2.0, 's/m', 0.01, 100.0,
          'α_g of the smooth law (2.18)'),
    Param('gearbox.lockup_speed_mps', FLOAT, 0.0, 'm/s', 0.0, 40.0,
          'torque converter: below this vehicle speed the converter is open and the '
          'transmission efficiency is gearbox.unlocked_efficiency; 0 = no converter model',
          allow_zero=True),
    Param('gearbox.unlocked_efficiency', FLOAT, 0.85, '-', 0.3, 1.0,
          'transmission efficiency η_t (2.19) with the converter open (slip losses); with '
          'gearbox.converter_slip_factor > 0 only the shift decision uses it'),
    Param('gearbox.converter_slip_factor', FLOAT, 0.0, '-', 0.0, 2.0,
          'open torque converter as a fluid coupling (T1): slip s = κ (T_t/T_e,max(ω_s)) '
          '(ω_s/ω_t)², efficiency η_t (1 − s) on the traction intervals the engine turns at '
          'the gear speed (launch slip carries its own); 0 = the constant '
          'gearbox.unlocked_efficiency', allow_zero=True),
    Param('gearbox.converter_stall_speed_radps', FLOAT, 251.327, 'rad/s', 50.0, 700.0,
          'ω_s of (T1): the converter\'s stall speed (the engine speed at which it absorbs '
          'the full-load torque with the turbine held; 2400 rpm)'),
    Param('gearbox.load_shift', BOOL, True,
          description='load-aware gear choice (needs a full-load curve): a gear is left '
                      'for a lower one when it cannot deliver the demanded torque with '
                      'reserve, and not taken while it could not (a shift map whose shift '
                      'speeds rise with load)'),
    Param('gearbox.downshift_load_fraction', FLOAT, 0.9, '-', 0.3, 1.0,
          'load-aware shift: downshift when T_e/T_e,max in the current gear exceeds this'),
    Param('gearbox.upshift_load_fraction', FLOAT, 0.8, '-', 0.2, 1.0,
          'load-aware shift: upshift only into a gear where T_e/T_e,max stays below this'),
    Param('gearbox.shift_map_base_load', FLOAT, 1.0, '-', 0.0, 1.0,
          'shift map (S1): share of the load thresholds a gear may carry at or below '
          'gearbox.shift_map_low_speed_radps; rises linearly to 1 at '
          'gearbox.shift_map_full_speed_radps (heavier loads hold lower gears, higher '
          'engine speeds); 1 = off', allow_zero=True),
    Param('gearbox.shift_map_low_speed_radps', FLOAT, 0.0, 'rad/s', 0.0, 1000.0,
          'shift map (S1): engine speed up to which only the base load is accepted',
          allow_zero=True),
    Param('gearbox.shift_map_full_speed_radps', FLOAT, 0.0, 'rad/s', 0.0, 2000.0,
          'shift map (S1): engine speed from which the full load thresholds apply; 0 = off',
          allow_zero=True),
)


def machine_torque(force_n, wheel_radius_m, ratio, efficiency):
    """Machine torque T = F r_w / (γ η_t^sign(F)) [N·m], (2.19)/(2.31).

    η_t divides in traction (F > 0) and multiplies in braking (F < 0). Arrays or floats.
    """
    xp = ops(force_n, efficiency, ratio)
    if xp is not np:
        return wheel_torque(force_n, wheel_radius_m, ratio, efficiency)
    f = as_values(force_n, xp)
    eta = xp.where(f >= 0, 1.0 / efficiency, efficiency)
    return f * wheel_radius_m * eta / ratio


@jitable
def wheel_torque(force_n, wheel_radius_m, ratio, efficiency):
    """:func:`machine_torque` of one interval (floats, compiled kernels): F r_w η^∓ / γ."""
    return force_n * wheel_radius_m * (1.0 / efficiency if force_n >= 0 else efficiency) / ratio


CONVERTER_MAX_SLIP = 0.5     # (T1) beyond the coupling range: the clip


@jitable
def coupling_slip(turbine_torque_nm, stall_over_turbine_speed, stall_torque_nm, slip_factor):
    """κ (T_t/T_s) (ω_s/ω_t)² of (T1), unclipped and unguarded: floats or arrays alike.

    The one expression of the slip, shared by :func:`converter_slip` (one interval, the
    kernels) and :func:`converter_efficiency` (arrays, the element-wise chain).
    """
    r = stall_over_turbine_speed
    return slip_factor * turbine_torque_nm / stall_torque_nm * r * r


@jitable
def converter_slip(turbine_torque_nm, turbine_speed_radps, stall_torque_nm, stall_speed_radps,
                   slip_factor):
    """Slip s of an open torque converter in its coupling range (T1) [-], floats.

    A fluid coupling transmits T = C ω_p² s near s = 0 (the circulating flow's momentum
    change grows with the slip; the capacity with the square of the pump speed), so at the
    turbine torque T_t and speed ω_t the slip is s = T_t/(C ω_t²) to first order. The
    converter is sized to the engine: at stall (turbine held) it absorbs the full-load
    torque T_s = T_e,max(ω_s) at its stall speed ω_s, T_s = K ω_s², and the coupling slope
    is C = K/κ, so

        s = κ (T_t / T_s) (ω_s / ω_t)²,  clipped to [0, :data:`CONVERTER_MAX_SLIP`]   (T1)

    (κ = ``gearbox.converter_slip_factor``: the stall capacity over the coupling slope;
    0.1-0.3 for the capacity factors of automotive converters near their coupling point).
    Light cruise slips little, a moderate acceleration in a low gear more: the loss
    T_t ω_t s/(1 − s) is charged as the efficiency (1 − s) with the engine kept at the
    turbine speed (the torque multiplication below the coupling point is not modelled).
    """
    if not (slip_factor > 0.0 and turbine_torque_nm > 0.0 and turbine_speed_radps > 0.0
            and stall_torque_nm > 0.0):
        return 0.0
    s = coupling_slip(turbine_torque_nm, stall_speed_radps / turbine_speed_radps,
                      stall_torque_nm, slip_factor)
    return CONVERTER_MAX_SLIP if s > CONVERTER_MAX_SLIP else s


@jitable
def coupling_efficiency(force_n, speed_mps, ratio, wheel_radius_m, efficiency,
                        launch_speed_radps, stall_torque_nm, stall_speed_radps, slip_factor):
    """η_t (1 − s) of the open converter on one traction interval in gear ``ratio`` (T1), floats.

    s of :func:`converter_slip` at the turbine torque of the locked drivetrain (2.19) and the
    gear speed ω_t = γ v/r_w (2.20); η_t = ``efficiency`` while ω_t is below the launch speed
    (the launch slip's engine speed hold carries the converter's slip there). The scalar
    form of :func:`converter_efficiency`, for the ICEV and the parallel-hybrid kernels.
    """
    w_t = ratio * speed_mps / wheel_radius_m
    if w_t < launch_speed_radps:
        return efficiency
    t_t = wheel_torque(force_n, wheel_radius_m, ratio, efficiency)
    return efficiency * (1.0 - converter_slip(t_t, w_t, stall_torque_nm, stall_speed_radps,
                                              slip_factor))


def converter_efficiency(force_n, speed_mps, ratio, wheel_radius_m, efficiency, eta,
                         lockup_speed_mps, launch_speed_radps, stall_torque_nm, slip_factor,
                         stall_speed_radps):
    """Transmission efficiency of each interval with the open converter's slip (T1).

    ``eta``: the efficiency the gear was chosen with (``gearbox.unlocked_efficiency`` below
    ``lockup_speed_mps``, else η_t = ``efficiency``). On traction intervals (F > 0, v > 0)
    below the lock-up speed it becomes η_t (1 − s), s of :func:`converter_slip` at the
    turbine torque F r_w/(γ η_t) and the gear speed ω_t = γ v/r_w, and η_t while ω_t is below
    the launch speed (the launch slip's engine speed hold carries the converter's slip
    there); elsewhere ``eta``. Arrays or floats, the arithmetic of
    :func:`energy_models.icev_kernel.converter_efficiency`.
    """
    xp = ops(force_n, speed_mps, ratio)
    f = as_values(force_n, xp)
    v = as_values(speed_mps, xp)
    w_t = ratio * v / wheel_radius_m
    t_t = f * wheel_radius_m * (1.0 / efficiency) / ratio
    r = stall_speed_radps / xp.where(w_t > 0, w_t, 1.0)
    s = xp.where((t_t > 0) & (w_t > 0), coupling_slip(t_t, r, stall_torque_nm, slip_factor),
                 0.0)
    s = xp.where(s > CONVERTER_MAX_SLIP, CONVERTER_MAX_SLIP, s)
    slipping = xp.where(w_t < launch_speed_radps, efficiency, efficiency * (1.0 - s))
    open_traction = (v < lockup_speed_mps) & (v > 0) & (f > 0)
    return xp.where(open_traction, slipping, eta)


def machine_speed(speed_mps, wheel_radius_m, ratio):
    """Machine speed ω = γ v / r_w [rad/s], (2.20)/(2.32)."""
    return ratio * np.asarray(speed_mps, dtype=float) / wheel_radius_m


def smooth_ratio(speed_mps, ratios, shift_speeds_mps, sharpness_spm=2.0):
    """Smooth gear-ratio law Γ(v) of (2.18), from γ_1 at low speed to γ_G at high speed.

    Γ(v) = γ_1 + Σ_g ½ (γ_g+1 - γ_g)(1 + sin(arctan(α (v - v_sh,g)))), with
    sin(arctan(x)) = x / √(1 + x²). Arrays or a float speed.
    """
    xp = ops(speed_mps)
    v = as_values(speed_mps, xp)
    out = float(ratios[0]) if xp is not np else np.full(v.shape, float(ratios[0]))
    for g, v_sh in enumerate(shift_speeds_mps):
        x = sharpness_spm * (v - v_sh)
        out = out + 0.5 * (ratios[g + 1] - ratios[g]) * (1.0 + x / xp.sqrt(1.0 + x * x))
    return out


def gear_bounds(speed_mps, upshift_mps, downshift_mps):
    """Lowest and highest admissible gear index (0-based) at each speed.

    A gear above g is required once v ≥ the upshift speed of g; gear g+1 is allowed down to
    its downshift speed. Without hysteresis both bounds coincide. Arrays or a float speed
    (then the shift speeds are best given as tuples).
    """
    xp = ops(speed_mps)
    v = as_values(speed_mps, xp)
    return (xp.searchsorted(upshift_mps, v, side='right'),
            xp.searchsorted(downshift_mps, v, side='right'))


def load_gear_bounds(lo, hi, load_fraction, valid, upshift_load=0.8, downshift_load=0.9):
    """Speed bounds (:func:`gear_bounds`) narrowed by the load each gear would carry.

    ``load_fraction[g]`` is T_e,demand/T_e,max(ω_e) of gear g on each interval and
    ``valid[g]`` marks where gear g is within the engine's speed range (sequences over the
    G gears of arrays over the intervals, or of floats for one interval). The highest gear
    kept is the highest valid one with load ≤ ``downshift_load`` (so a gear that cannot
    deliver with reserve is left: kickdown); the lowest gear required (the upshift) is capped
    at the highest valid one with load ≤ ``upshift_load`` (so under load the upshift waits:
    the shift speeds of a real shift map rise with the pedal). Where no valid gear meets the
    downshift load, the valid gear with the lowest load (the most reserve; the first of
    equal ones) is used: only then can the engine's full load clip. Returns the new
    (lo, hi), lo ≤ hi. One loop over the gears, element-wise over the intervals.
    """
    xp = ops(lo)
    best, best_load, hi_dn, hi_up = 0, np.inf, -1, -1
    for g, (load_g, valid_g) in enumerate(zip(load_fraction, valid)):
        lam = xp.where(valid_g, load_g, np.inf)
        better = lam < best_load                 # argmin: the first of equal loads
        best = xp.where(better, g, best)
        best_load = xp.where(better, lam, best_load)
        hi_dn = xp.where(lam <= downshift_load, g, hi_dn)
        hi_up = xp.where(lam <= upshift_load, g, hi_up)
    hi_dn = xp.where(hi_dn < 0, best, hi_dn)
    hi_up = xp.where(hi_up < 0, xp.minimum(best, hi_dn), xp.minimum(hi_up, hi_dn))
    new_hi = xp.minimum(hi, hi_dn)
    new_lo = xp.minimum(lo, xp.minimum(hi_up, new_hi))
    return new_lo, new_hi


@jitable
def bisect_right(a, x):
    """Number of values of the sorted sequence ``a`` at or below ``x`` (np.searchsorted right)."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@jitable
def hold_gear(gear0, lo, hi):
    """The gear rule of :func:`select_gears` on one interval: g = clip(g_prev, lo, hi)."""
    return min(max(gear0, lo), hi)


@jitable
def shift_gear(speed_mps, gear0, upshift_mps, downshift_mps):
    """Gear index of one interval after ``gear0`` with the speed bounds of :func:`gear_bounds`."""
    return hold_gear(gear0, bisect_right(upshift_mps, speed_mps),
                     bisect_right(downshift_mps, speed_mps))


def select_gears(speed_mps, upshift_mps, downshift_mps, gear0, bounds=None):
    """Gear index per interval with hysteresis: g_k = clip(g_k-1, lo_k, hi_k), g_-1 = gear0.

    Vectorised over runs of constant bounds (the gear can only change where a bound
    changes), so the cost grows with the number of threshold crossings, not samples.
    ``bounds`` = (lo, hi) replaces the speed bounds (e.g. :func:`load_gear_bounds`); one
    implementation for the batch and the one-interval online path. Returns (gears as int
    array, last gear).
    """
    if bounds is None and speed_mps.__class__ is float:    # one interval, shift speeds a tuple
        g = hold_gear(int(gear0), _bisect(upshift_mps, speed_mps),
                      _bisect(downshift_mps, speed_mps))
        return g, g
    lo, hi = bounds if bounds is not None else gear_bounds(speed_mps, upshift_mps,
                                                           downshift_mps)
    if ops(lo) is not np:           # the online step: one interval as plain numbers
        g = hold_gear(int(gear0), int(lo), int(hi))
        return g, g
    n = len(lo)
    if n == 0:
        return lo, gear0
    if n == 1:                      # the online path: one interval
        g = min(max(int(gear0), int(lo[0])), int(hi[0]))
        return np.array([g], dtype=lo.dtype), g
    if np.array_equal(lo, hi):
        return lo, int(lo[-1])
    change = np.flatnonzero((np.diff(lo) != 0) | (np.diff(hi) != 0)) + 1
    starts = np.concatenate(([0], change))
    values = np.empty(len(starts), dtype=lo.dtype)
    g = int(gear0)
    for r, s in enumerate(starts.tolist()):
        lo_s, hi_s = int(lo[s]), int(hi[s])
        g = lo_s if g < lo_s else (hi_s if g > hi_s else g)
        values[r] = g
    lengths = np.diff(np.concatenate((starts, [n])))
    return np.repeat(values, lengths), g


@dataclass(frozen=True)
class Gearbox:
    """Discrete gearbox (or the smooth law) with overall ratios γ_e,g = ratio_g × final drive."""

    overall_ratios: np.ndarray
    upshift_mps: np.ndarray
    downshift_mps: np.ndarray
    law: str = 'discrete'
    sharpness_spm: float = 2.0

    def __post_init__(self):
        """Keep the ratios and shift speeds also as tuples of floats (the one-interval path)."""
        for name in ('overall_ratios', 'upshift_mps', 'downshift_mps'):
            object.__setattr__(self, '_' + name,
                               tuple(np.asarray(getattr(self, name), dtype=float).tolist()))

    @classmethod
    def from_config(cls, cfg):
        """Build from a validated config (checks shift-speed lists against the ratios)."""
        ratios = np.asarray(cfg['gearbox.ratios'], dtype=float) * cfg['gearbox.final_drive']
        up = np.asarray(cfg['gearbox.upshift_speeds_mps'], dtype=float)
        down = np.asarray(cfg['gearbox.downshift_speeds_mps'] or up, dtype=float)
        return cls(ratios, up, down, cfg['gearbox.shift_law'], cfg['gearbox.smooth_sharpness_spm'])

    @property
    def ratio_values(self):
        """The overall ratios γ_e,g as a tuple of floats (cheap to loop over)."""
        return self._overall_ratios

    @property
    def n_gears(self):
        """Number of gears G."""
        return len(self.overall_ratios)

    def ratios(self, speed_mps, gear0=0, load=None):
        """Shift law γ_e = Γ(v) (2.17): (overall ratio, gear index) per interval, last gear.

        ``load`` = (load_fraction, valid, upshift_load, downshift_load) makes the discrete
        choice load-aware (:func:`load_gear_bounds`); the smooth law ignores it. A float
        speed (one interval) gives a float ratio and int gears.
        """
        if ops(speed_mps) is not np:
            up, down, ratios = self._upshift_mps, self._downshift_mps, self._overall_ratios
        else:
            up, down, ratios = self.upshift_mps, self.downshift_mps, self.overall_ratios
        if self.law == 'smooth':
            gamma = smooth_ratio(speed_mps, ratios, up, self.sharpness_spm)
            gears = ops(speed_mps).searchsorted(up, speed_mps, side='right')
            if ops(speed_mps) is not np:
                return gamma, gears, gears
            return gamma, gears, int(gears[-1]) if len(gears) else gear0
        bounds = None
        if load is not None and self.n_gears > 1:
            lo, hi = gear_bounds(speed_mps, up, down)
            bounds = load_gear_bounds(lo, hi, *load)
        gears, last = select_gears(speed_mps, up, down, gear0, bounds)
        return ratios[gears], gears, last


def check_gearbox(values):
    """Cross-parameter rules of the gearbox (used by the config validator)."""
    if values['vehicle.powertrain'] not in ('icev', 'hev_parallel'):
        return
    n = len(values['gearbox.ratios'])
    up = values['gearbox.upshift_speeds_mps']
    down = values['gearbox.downshift_speeds_mps'] or up
    if len(up) != n - 1:
        raise ConfigError(f'gearbox.upshift_speeds_mps has {len(up)} values: need one per '
                          f'gear change, {n - 1} for {n} gearbox.ratios')
    if len(down) != n - 1:
        raise ConfigError(f'gearbox.downshift_speeds_mps has {len(down)} values: need {n - 1} '
                          '(or leave it empty for no hysteresis)')
    if any(b <= a for a, b in zip(up, up[1:])):
        raise ConfigError(f'gearbox.upshift_speeds_mps = {up} must increase strictly')
    if any(d > u for d, u in zip(down, up)):
        raise ConfigError(f'gearbox.downshift_speeds_mps = {down} must each be ≤ the '
                          f'upshift speed of the same gear {up}')
    if any(d2 <= d1 for d1, d2 in zip(down, down[1:])):
        raise ConfigError(f'gearbox.downshift_speeds_mps = {down} must increase strictly')
