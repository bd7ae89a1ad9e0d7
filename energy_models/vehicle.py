"""Vehicle powertrain chains for engine (ICEV) and battery-electric (BEV) vehicles.

A powertrain is a chain of the component models (pvlib's "model chain"): road load (2.1)-(2.3)
→ wheel force → transmission (2.19)/(2.31) → machine (2.24)/(2.36) → battery (2.39)/(2.41).
``Powertrain.run(intervals, state)`` is vectorised over intervals and carries the sequential
state (gear with hysteresis, SoC) in and out, so the batch path runs it once over a whole
profile and the online estimator runs it on one interval at a time: one implementation.
"""
from dataclasses import asdict, dataclass, fields

import numpy as np

from . import battery as _battery
from . import drivetrain as _drivetrain
from . import engine as _engine
from . import motor as _motor
from . import road_load as _road_load
from .elementwise import ops
from .params import FLOAT, Param, STR

PARAMETERS = (
    Param('vehicle.name', STR, 'vehicle', description='free-text name shown in summaries'),
    Param('vehicle.mass_kg', FLOAT, 1500.0, 'kg', 20.0, 60000.0,
          'vehicle mass m with occupants/payload (test mass)'),
    Param('vehicle.rotating_mass_kg', FLOAT, 0.0, 'kg', 0.0, 10000.0,
          'equivalent mass of rotating parts m_r; m_t = m + m_r (2.1)'),
)


@dataclass(frozen=True)
class PowertrainState:
    """Sequential state carried between intervals: gear index, SoC, engine running."""

    gear: int = 0
    soc: float = float('nan')
    engine_on: bool = True

    def to_dict(self):
        """JSON-able dict."""
        return asdict(self)

    def evolve(self, *parts, **changes):
        """A copy with ``changes`` applied (``dataclasses.replace`` without its per-call cost).

        The online estimator makes one new state per sample; ``replace`` re-runs the
        dataclass machinery (about 5 µs), a dict copy does the same for these plain fields.
        ``parts``: dicts of field changes applied before ``changes`` (no merged keyword dict).
        """
        new = object.__new__(type(self))
        d = new.__dict__
        d.update(self.__dict__)
        for part in parts:
            d.update(part)
        d.update(changes)
        return new

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict` (unknown keys ignored; subclasses' fields included)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


SOURCE_ESTIMATED, SOURCE_MEASURED_TORQUE, SOURCE_MEASURED_POWER = 0, 1, 2


def _source(xp, n):
    """Per-interval source codes, all estimated (int8 array, or 0 for one interval)."""
    return SOURCE_ESTIMATED if xp is not np else np.zeros(n, dtype=np.int8)


def _common(iv, road):
    f_w = road.wheel_force(iv)
    return f_w, dict(t_s=iv.t_s, dt_s=iv.dt_s, speed_mps=iv.speed_mps, accel_mps2=iv.accel_mps2,
                     slope_rad=iv.slope_rad, wheel_force_n=f_w,
                     wheel_power_w=f_w * iv.speed_mps)


class Powertrain:
    """Base class: a configured vehicle that maps intervals to powers and carries state."""

    kind = None

    def __init__(self, cfg):
        self.cfg = cfg
        self.road = _road_load.RoadLoad.from_config(cfg)
        self.wheel_radius_m = cfg['vehicle.wheel_radius_m']
        self.efficiency = cfg['vehicle.drivetrain_efficiency']

    def initial_state(self):
        """State at the start of a trip (first gear, configured initial SoC)."""
        return PowertrainState()

    def run(self, iv, state):
        """Outputs (dict of values per interval) and the state after the last one.

        ``iv``: :class:`~energy_models.profile.Intervals` of numpy arrays (batch: outputs are
        arrays), or of Python floats for the one interval of the online step
        (:func:`~energy_models.profile.one_interval`: outputs are floats, ints and bools).
        Subclasses write the chain once on :mod:`energy_models.elementwise` operations.
        """
        raise NotImplementedError

    def rest(self, state, duration_s):
        """State after a pause of ``duration_s`` with no data (default: unchanged)."""
        return state

    @property
    def has_battery(self):
        """Whether the powertrain has a traction battery (SoC applies)."""
        return False

    @property
    def has_engine(self):
        """Whether the powertrain burns fuel."""
        return False


class Icev(Powertrain):
    """Engine vehicle: road load → gearbox → Willans engine (2.16)-(2.29)."""

    kind = 'icev'

    def __init__(self, cfg):
        super().__init__(cfg)
        self.gearbox = _drivetrain.Gearbox.from_config(cfg)
        self.engine = _engine.Engine.from_config(cfg)
        self.lockup_speed_mps = cfg['gearbox.lockup_speed_mps']
        self.unlocked_efficiency = cfg['gearbox.unlocked_efficiency']
        self.load_shift = (cfg['gearbox.load_shift'] and self.engine.full_load_model != 'none'
                           and self.gearbox.n_gears > 1)
        self.shift_loads = (cfg['gearbox.upshift_load_fraction'],
                            cfg['gearbox.downshift_load_fraction'])
        self.shift_map = (cfg['gearbox.shift_map_base_load'],
                          cfg['gearbox.shift_map_low_speed_radps'],
                          cfg['gearbox.shift_map_full_speed_radps'])

    @property
    def has_engine(self):
        """An ICEV burns fuel."""
        return True

    def run(self, iv, state):
        """Backward ICEV chain; measured engine torque/speed or fuel power override it."""
        f_w, out = _common(iv, self.road)
        xp = ops(f_w)
        eta = self.efficiency
        if self.lockup_speed_mps > 0:            # converter open below the lock-up speed
            eta = xp.where(iv.speed_mps < self.lockup_speed_mps, self.unlocked_efficiency, eta)
        load = None
        if self.load_shift:                      # the gear each interval's demand allows
            load = _engine.gear_load_fractions(self.engine, f_w, iv.speed_mps,
                                               self.gearbox.ratio_values,
                                               self.wheel_radius_m, eta,
                                               self.shift_map) + self.shift_loads
        gamma, gears, last_gear = self.gearbox.ratios(iv.speed_mps, state.gear, load)
        eo = _engine.engine_operation(self.engine, f_w, iv.speed_mps, gamma,
                                      self.wheel_radius_m, eta)
        t_m = iv.measured.get('engine_torque_nm')
        w_m = iv.measured.get('engine_speed_radps')
        pf_m = iv.measured.get('fuel_power_w')
        source = _source(xp, len(f_w) if xp is np else 1)
        if t_m is not None and w_m is not None:
            use = xp.isfinite(t_m) & xp.isfinite(w_m)
            if xp.any(use):
                eo['fuel_power_w'] = xp.where(
                    use, _engine.measured_fuel_power(self.engine, xp.where(use, t_m, 0.0),
                                                     xp.where(use, w_m, 0.0)),
                    eo['fuel_power_w'])
                eo['engine_torque_nm'] = xp.where(use, t_m, eo['engine_torque_nm'])
                eo['engine_speed_radps'] = xp.where(use, w_m, eo['engine_speed_radps'])
                source = xp.where(use, SOURCE_MEASURED_TORQUE, source)
        if pf_m is not None:
            use = xp.isfinite(pf_m)
            eo['fuel_power_w'] = xp.where(use, pf_m, eo['fuel_power_w'])
            source = xp.where(use, SOURCE_MEASURED_POWER, source)
        out.update(eo, gear=gears, engine_source=source,
                   friction_brake_power_w=xp.where(f_w < 0, -f_w * iv.speed_mps, 0.0))
        return out, state.evolve(gear=last_gear)


class Bev(Powertrain):
    """Battery-electric vehicle: road load → reductor → quadratic motor → battery (2.30)-(2.45)."""

    kind = 'bev'

    def __init__(self, cfg):
        super().__init__(cfg)
        self.motor = _motor.QuadraticMotor.from_config(cfg)
        self.battery = _battery.Battery.from_config(cfg)
        self.ratio = cfg['motor.gear_ratio']
        self.regen_fraction = cfg['motor.regen_fraction']
        self.regen_min_speed_mps = cfg['motor.regen_min_speed_mps']
        self.aux_power_w = cfg['electrical.aux_power_w']

    @property
    def has_battery(self):
        """A BEV has a traction battery."""
        return True

    def initial_state(self):
        """Start at the configured initial SoC."""
        return PowertrainState(soc=self.cfg['battery.soc_init'])

    def run(self, iv, state):
        """Backward BEV chain, P_l = P_m + P_aux (2.38); measured values override it."""
        f_w, out = _common(iv, self.road)
        mo = _motor.motor_operation(self.motor, f_w, iv.speed_mps, self.ratio,
                                    self.wheel_radius_m, self.efficiency, self.regen_fraction,
                                    self.regen_min_speed_mps)
        xp = ops(f_w)
        source = _source(xp, len(f_w) if xp is np else 1)
        t_m = iv.measured.get('motor_torque_nm')
        w_m = iv.measured.get('motor_speed_radps')
        if t_m is not None and w_m is not None:
            use = xp.isfinite(t_m) & xp.isfinite(w_m)
            if xp.any(use):
                pm = self.motor.electric_power(xp.where(use, t_m, 0.0), xp.where(use, w_m, 0.0))
                # as in the backward path, the machine is off at standstill without torque
                pm = xp.where((iv.speed_mps == 0) & (abs(xp.where(use, t_m, 0.0)) < 1.0),
                              0.0, pm)
                mo['motor_power_w'] = xp.where(use, pm, mo['motor_power_w'])
                mo['motor_torque_nm'] = xp.where(use, t_m, mo['motor_torque_nm'])
                mo['motor_speed_radps'] = xp.where(use, w_m, mo['motor_speed_radps'])
                source = xp.where(use, SOURCE_MEASURED_TORQUE, source)
        p_l = mo['motor_power_w'] + self.aux_power_w                       # (2.38)
        p_meas = iv.measured.get('battery_power_w')
        if p_meas is not None:
            use = xp.isfinite(p_meas)
            p_l = xp.where(use, p_meas, p_l)
            source = xp.where(use, SOURCE_MEASURED_POWER, source)
        bo, soc = self.battery.simulate(p_l, iv.dt_s, state.soc)
        out.update(mo, motor_source=source, **bo)
        return out, state.evolve(soc=soc)
