"""Traction battery: equivalent circuit, constant-efficiency and lossless models, SoC.

Equations (2.38)-(2.41). Units: W, V, A, Ω, C (capacity in the model; Ah in configs).
Sign convention: P_l (terminal) and P_b (electrochemical) positive when discharging;
the current I_b is positive when discharging here (sensor_msgs/BatteryState uses the
opposite sign; the ROS adapter converts).
"""
from dataclasses import dataclass
import math

import numpy as np

from . import battery_kernel as _bk
from .elementwise import ops
from .params import ConfigError, FLOAT, FLOAT_LIST, Param, REQUIRED, STR

_BATT = ('bev', 'hev_parallel', 'hev_series', 'ebike')

PARAMETERS = (
    Param('battery.model', STR, 'circuit', choices=('circuit', 'efficiency', 'lossless'),
          description='equivalent circuit (2.39), constant efficiency (2.40), or P_b = P_l'),
    Param('battery.capacity_ah', FLOAT, REQUIRED, 'Ah', 0.1, 5000.0,
          'capacity Q_b (usable charge between SoC 0 and 1)', required_for=_BATT,
          fallback=1.0),
    Param('battery.ocv_v', FLOAT_LIST, REQUIRED, 'V', 1.0, 2000.0,
          'open-circuit voltage V_b0: one value, or a table over battery.ocv_soc',
          required_for=_BATT, fallback=[1.0], min_len=1, max_len=200),
    Param('battery.ocv_soc', FLOAT_LIST, [], '-', 0.0, 1.0,
          'SoC breakpoints of the V_b0 table (increasing; empty for a constant)', max_len=200),
    Param('battery.resistance_ohm', FLOAT_LIST, [0.0], 'Ohm', 0.0, 100.0,
          'internal resistance R_b: one value, or a table over battery.resistance_soc',
          min_len=1, max_len=200),
    Param('battery.resistance_soc', FLOAT_LIST, [], '-', 0.0, 1.0,
          'SoC breakpoints of the R_b table (increasing; empty for a constant)', max_len=200),
    Param('battery.efficiency', FLOAT, 0.95, '-', 0.5, 1.0,
          'η_b of the constant-efficiency model (2.40)'),
    Param('battery.soc_init', FLOAT, 0.9, '-', 0.0, 1.0,
          'state of charge at start (used when no saved state exists)'),
    Param('battery.soc_min', FLOAT, 0.1, '-', 0.0, 1.0, 'lower end of the SoC window',
          runtime=True),
    Param('battery.soc_max', FLOAT, 0.95, '-', 0.0, 1.0, 'upper end of the SoC window',
          runtime=True),
    Param('battery.max_discharge_power_w', FLOAT, 0.0, 'W', 100.0, 2e6,
          'terminal power limit when discharging; 0 = none', allow_zero=True, runtime=True),
    Param('battery.max_charge_power_w', FLOAT, 0.0, 'W', 100.0, 2e6,
          'terminal power limit when charging (magnitude); 0 = none', allow_zero=True,
          runtime=True),
    Param('battery.max_discharge_current_a', FLOAT, 0.0, 'A', 0.1, 1e5,
          'discharge current limit; 0 = none', allow_zero=True),
    Param('battery.max_charge_current_a', FLOAT, 0.0, 'A', 0.1, 1e5,
          'charge current limit (magnitude); 0 = none', allow_zero=True),
    Param('battery.min_voltage_v', FLOAT, 0.0, 'V', 1.0, 2000.0,
          'minimum terminal voltage when discharging; 0 = none', allow_zero=True),
    Param('battery.max_voltage_v', FLOAT, 0.0, 'V', 1.0, 2000.0,
          'maximum terminal voltage when charging; 0 = none', allow_zero=True),
    Param('charger.efficiency', FLOAT, 0.90, '-', 0.5, 1.0,
          'η_ch of the on-board charger, AC from the wall to DC at the battery (wall energy)'),
    Param('charger.power_w', FLOAT, 7200.0, 'W', 500.0, 400e3,
          'DC charging power P_ch for the wall-energy conversion (battery charge loss)'),
    Param('charger.standby_power_w', FLOAT, 0.0, 'W', 0.0, 5000.0,
          'P_sb drawn while the car charges (12 V loads, battery management, coolant pump), '
          'paid over the charging time (C2)'),
)


def wall_energy_j(battery_energy_j, ocv_v, resistance_ohm, charger_efficiency=0.90,
                  charge_power_w=7200.0, standby_power_w=0.0):
    """AC energy from the wall [J] that puts back ``battery_energy_j`` of chemical energy.

    Recharging at DC power P_ch through the circuit (2.39): the cell chemistry receives
    P_b = V_b0 I with P_ch = V_b0 I + R_b I² (I < 0 here by magnitude), so the charge
    efficiency is η_b,ch = V_b0 I / P_ch = 2 V_b0 / (V_b0 + √(V_b0² + 4 R_b P_ch)); the charger
    loses (1 − η_ch) of the AC energy::

        E_wall = E_b / (η_b,ch · η_ch)                                             (C1)

    The loads that run while the car charges (P_sb: 12 V control units, battery management,
    coolant pump) are drawn for the charging time t_ch = E_b / (η_b,ch P_ch)::

        E_wall = E_b / (η_b,ch · η_ch) · (1 + η_ch P_sb / P_ch)                   (C2)

    so the charge is the less efficient the lower its power (a 200 W standby costs 13 % at
    1.4 kW, 1.6 % at 11 kW). This is what the EPA BEV procedure (SAE J1634) measures: the AC
    recharge energy after the test divided by the distance. ``battery_energy_j`` ≤ 0 (net
    regeneration) gives 0.
    """
    root = math.sqrt(ocv_v * ocv_v + 4.0 * resistance_ohm * charge_power_w)
    eta_b = 2.0 * ocv_v / (ocv_v + root)
    return (max(0.0, float(battery_energy_j)) / (eta_b * charger_efficiency)
            * (1.0 + charger_efficiency * standby_power_w / charge_power_w))


def battery_current(terminal_power_w, ocv_v, resistance_ohm):
    """Current I_b [A] of the equivalent circuit (2.39) for a terminal power P_l [W] (floats).

    I_b = (V_b0 - √(V_b0² - 4 R_b P_l)) / (2 R_b), evaluated as 2 P_l / (V_b0 + √(...)),
    which is exact, free of cancellation for small P_l and valid for R_b = 0
    (:func:`energy_models.battery_kernel.current`). The caller must keep
    P_l ≤ V_b0²/(4 R_b) (see :meth:`Battery.operate`). Floats, or arrays element by element.
    """
    if ops(terminal_power_w, ocv_v, resistance_ohm) is np:
        return np.vectorize(_bk.current, otypes=[float])(terminal_power_w, ocv_v,
                                                         resistance_ohm, 0, 1.0)
    return _bk.current(terminal_power_w, ocv_v, resistance_ohm, 0, 1.0)


def terminal_power(current_a, ocv_v, resistance_ohm):
    """P_l = V_b I_b = V_b0 I_b - R_b I_b² [W], the inverse of :func:`battery_current`."""
    if ops(current_a, ocv_v, resistance_ohm) is np:
        return np.vectorize(_bk.terminal_power, otypes=[float])(current_a, ocv_v,
                                                                resistance_ohm, 0, 1.0)
    return _bk.terminal_power(current_a, ocv_v, resistance_ohm, 0, 1.0)


def _rows(name, *arrays):
    """Run the array loop ``name`` of :mod:`energy_models.battery_kernel` (compiled or not).

    ``arrays``: the loop's arguments, outputs last (numpy arrays, filled in).
    """
    fn, compiled = _bk.rows_kernel(name)
    if compiled:
        fn(*arrays)
        return
    args = [a.tolist() for a in arrays]     # the Python loop: lists index faster
    fn(*args)
    for a, x in zip(arrays, args):
        a[...] = x


def _table(soc, xs, ys, xp=None):
    """ys(xs) at ``soc``: floats by :func:`~energy_models.ems_kernel.interp`, arrays by numpy.

    ``xp``: the namespace of ``soc`` when the caller knows it already (skips :func:`ops`).
    """
    if xp is None:
        xp = ops(soc)
    if xp is not np:
        return ys[0] if len(ys) == 1 else xp.interp(soc, xs, ys)
    if len(ys) == 1:
        return np.full(np.shape(soc), ys[0])
    return np.interp(soc, xs, ys)


@dataclass(frozen=True)
class Battery:
    """Battery model with SoC-dependent V_b0 and R_b tables and operating limits."""

    model: str
    capacity_c: float
    ocv_soc: tuple
    ocv_v: tuple
    r_soc: tuple
    r_ohm: tuple
    efficiency: float = 0.95
    soc_min: float = 0.0
    soc_max: float = 1.0
    max_discharge_power_w: float = 0.0
    max_charge_power_w: float = 0.0
    max_discharge_current_a: float = 0.0
    max_charge_current_a: float = 0.0
    min_voltage_v: float = 0.0
    max_voltage_v: float = 0.0

    @classmethod
    def from_config(cls, cfg):
        """Build from a validated config (capacity converted Ah → C)."""
        s = cfg.section('battery')
        return cls(s['model'], 3600.0 * s['capacity_ah'], tuple(s['ocv_soc']),
                   tuple(s['ocv_v']), tuple(s['resistance_soc']), tuple(s['resistance_ohm']),
                   s['efficiency'], s['soc_min'], s['soc_max'], s['max_discharge_power_w'],
                   s['max_charge_power_w'], s['max_discharge_current_a'],
                   s['max_charge_current_a'], s['min_voltage_v'], s['max_voltage_v'])

    @property
    def soc_dependent(self):
        """True when V_b0 or R_b vary with SoC (the SoC recursion is then nonlinear)."""
        return len(self.ocv_v) > 1 or (self.model == 'circuit' and len(self.r_ohm) > 1)

    def ocv(self, soc):
        """Open-circuit voltage V_b0(ξ_b) [V]."""
        return _table(soc, self.ocv_soc, self.ocv_v)

    def resistance(self, soc, xp=None):
        """Internal resistance R_b(ξ_b) [Ω] (0 for the efficiency and lossless models).

        ``xp``: the namespace of ``soc`` when the caller has it (:func:`ops`).
        """
        if xp is None:
            xp = ops(soc)
        if self.model != 'circuit':
            return 0.0 if xp is not np else np.zeros(np.shape(soc))
        return _table(soc, self.r_soc, self.r_ohm, xp)

    def energy_capacity_j(self, soc=0.5):
        """Stored energy of a full battery ε_b = Q_b V_b0 [J] at the given SoC's voltage."""
        return float(self.capacity_c * self.ocv(soc))

    def __post_init__(self):
        """The parameter vector and tables of :mod:`energy_models.battery_kernel`."""
        bp = (float(_bk.MODELS.index(self.model)), self.efficiency,
              self.max_discharge_current_a, self.max_charge_current_a, self.min_voltage_v,
              self.max_voltage_v, self.max_discharge_power_w, self.max_charge_power_w)
        tables = (self.ocv_soc or (0.0,), self.ocv_v, self.r_soc or (0.0,), self.r_ohm)
        tables = tuple(tuple(float(x) for x in t) for t in tables)
        object.__setattr__(self, '_bp', bp)
        object.__setattr__(self, '_tables', tables)
        object.__setattr__(self, '_kernel_args', (np.array(bp),) + tuple(
            np.array(t) for t in tables))

    def kernel_args(self):
        """(parameter vector ``B_*``, V_b0 SoC, V_b0, R_b SoC, R_b) as float arrays.

        The battery arguments of the compiled kernels (:mod:`energy_models.battery_kernel`).
        """
        return self._kernel_args

    def current_bounds(self, v0, r, xp=None):
        """Admissible current range (I_min ≤ 0 charging, I_max ≥ 0 discharging) [A].

        Combines the maximum power transfer I ≤ V_b0/(2 R_b), current limits, terminal
        voltage limits (V_b = V_b0 - R_b I) and terminal power limits
        (:func:`energy_models.battery_kernel.current_bounds`). Arrays or floats (``xp``:
        their namespace when the caller has it, :func:`ops`).
        """
        if xp is None:
            xp = ops(v0, r)
        bp = self._bp
        if xp is not np:
            return _bk.current_bounds(v0, r, int(bp[0]), *bp[2:])
        v0, r = np.broadcast_arrays(np.asarray(v0, dtype=float), np.asarray(r, dtype=float))
        i_lo, i_hi = np.empty(v0.shape), np.empty(v0.shape)
        _rows('bounds_rows', v0.ravel(), r.ravel(), self._kernel_args[0], i_lo.reshape(-1),
              i_hi.reshape(-1))
        return i_lo, i_hi

    def terminal_window(self, soc):
        """(P_l,min, P_l,max) [W]: the terminal powers the limits admit at SoC ξ (floats)."""
        bp = self._bp
        v0, r = _bk.point_tables(soc, int(bp[0]), *self._tables)
        return _bk.terminal_window(v0, r, bp)

    def circuit_point(self, soc):
        """(V_b0 [V], R_b [Ω], maximum power transfer V_b0²/(4 R_b) [W] or inf) at a SoC."""
        v0, r = _bk.point_tables(float(soc), int(self._bp[0]), *self._tables)
        return v0, r, _bk.max_power(v0, r)

    def electrochemical_power(self, terminal_power_w, soc):
        """P_b [W] for terminal powers P_l at SoCs without the operating limits (2.39)/(2.40).

        Only the maximum power transfer V_b0²/(4 R_b) is applied (so the result is never
        NaN); :meth:`operate` applies every limit. Used to rank EMS candidates
        (:func:`energy_models.battery_kernel.chemical_power`). ``soc`` broadcasts.
        """
        if ops(terminal_power_w, soc) is not np:
            v0, r, p_max = self.circuit_point(soc)
            return _bk.chemical_power(terminal_power_w, v0, r, p_max, int(self._bp[0]),
                                      self.efficiency)
        p, s = np.broadcast_arrays(np.asarray(terminal_power_w, dtype=float),
                                   np.asarray(soc, dtype=float))
        out = np.empty(p.shape)
        _rows('chemical_rows', np.ascontiguousarray(p).ravel(), np.ascontiguousarray(s).ravel(),
              *self._kernel_args, out.reshape(-1))
        return out

    def operate(self, terminal_power_w, soc):
        """Operating point for a requested terminal power P_l [W] at SoC ξ_b (2.39)/(2.40).

        The request is clipped to the current bounds (reported, never NaN). Returns dict:
        terminal_power_w (delivered P_l), electric_power_w (P_b), current_a (positive
        discharging), voltage_v (terminal V_b), ocv_v, battery_clipped, battery_deficit_w
        (requested - delivered P_l). Arrays, or floats for one interval
        (:func:`energy_models.battery_kernel.operating_point`, on each interval).
        """
        if ops(terminal_power_w, soc) is not np:
            p_l, p_b, i, v, v0 = _bk.operating_point(terminal_power_w, soc, self._bp,
                                                     *self._tables)
            return dict(terminal_power_w=p_l, electric_power_w=p_b, current_a=i, voltage_v=v,
                        ocv_v=v0, battery_clipped=p_l != terminal_power_w,
                        battery_deficit_w=terminal_power_w - p_l)
        p_req, s = np.broadcast_arrays(np.asarray(terminal_power_w, dtype=float),
                                       np.asarray(soc, dtype=float))
        p_req = np.ascontiguousarray(p_req)
        out = np.empty((_bk.N_POINT,) + p_req.shape)
        _rows('operate_rows', p_req.ravel(), np.ascontiguousarray(s).ravel(),
              *self._kernel_args, out.reshape(_bk.N_POINT, -1))
        p_l = out[_bk.K_PL]
        return dict(terminal_power_w=p_l, electric_power_w=out[_bk.K_PB],
                    current_a=out[_bk.K_I], voltage_v=out[_bk.K_V], ocv_v=out[_bk.K_V0],
                    battery_clipped=p_l != p_req, battery_deficit_w=p_req - p_l)

    def simulate(self, terminal_power_w, dt_s, soc0, chunk=1024):
        """Operate over a sequence of intervals with Coulomb counting (2.41).

        ξ_k+1 = ξ_k - I_b,k Δt_k / Q_b, with the operating point of interval k evaluated at the
        SoC at its start. With SoC-dependent V_b0/R_b the recursion is solved as a fixed
        point (Picard iteration, vectorised) over chunks of ``chunk`` intervals: V_b0 and R_b
        change little within a chunk, so each converges to round-off in a few sweeps; an
        exact sequential fall-back covers the rest. Returns (operate() dict plus
        soc_start, soc (end of interval) and soc_out_of_window, last SoC). A float power and
        duration (one interval) give floats: the same step ξ_1 = ξ_0 - I_b Δt / Q_b.
        """
        if ops(terminal_power_w, dt_s) is not np:
            op = self.operate(terminal_power_w, soc0)
            soc = soc0 - op['current_a'] * dt_s / self.capacity_c
            op.update(soc_start=soc0, soc=soc,
                      soc_out_of_window=(soc < self.soc_min) | (soc > self.soc_max))
            return op, soc
        p = np.asarray(terminal_power_w, dtype=float)
        dt = np.asarray(dt_s, dtype=float)
        if not self.soc_dependent or len(p) <= chunk:
            op, soc_end = self._simulate_chunk(p, dt, float(soc0))
        else:
            parts, soc = [], float(soc0)
            for k in range(0, len(p), chunk):
                op_k, soc_k = self._simulate_chunk(p[k:k + chunk], dt[k:k + chunk], soc)
                parts.append((op_k, soc_k))
                soc = float(soc_k[-1])
            op = {key: np.concatenate([o[key] for o, _ in parts]) for key in parts[0][0]}
            soc_end = np.concatenate([s for _, s in parts])
        n = len(p)
        op['soc_start'] = np.concatenate(([float(soc0)], soc_end[:-1]))
        op['soc'] = soc_end
        op['soc_out_of_window'] = (soc_end < self.soc_min) | (soc_end > self.soc_max)
        return op, (float(soc_end[-1]) if n else float(soc0))

    def _simulate_chunk(self, p, dt, soc0):
        n = len(p)
        soc_start = np.full(n, soc0)
        for sweep in range(1 if not self.soc_dependent else 25):
            op = self.operate(p, soc_start)
            soc_end = soc0 - np.cumsum(op['current_a'] * dt) / self.capacity_c
            # sweep j makes the first j + 1 intervals exact: one sweep for one interval
            if not self.soc_dependent or sweep + 1 >= n:
                return op, soc_end
            new_start = np.concatenate(([soc0], soc_end[:-1]))
            if np.max(np.abs(new_start - soc_start)) <= 1e-15:
                return op, soc_end
            soc_start = new_start
        soc = soc0                  # did not converge: exact sequential recursion
        soc_end = np.empty(n)
        for k in range(n):
            soc_start[k] = soc
            soc -= float(self.operate(p[k:k + 1], np.array([soc]))['current_a'][0]
                         * dt[k]) / self.capacity_c
            soc_end[k] = soc
        return self.operate(p, soc_start), soc_end


class ScalarBattery:
    """Scalar (plain float) view of a :class:`Battery` for sequential loops (the hybrid EMS).

    The same relations as the vectorised model, on Python floats: V_b0(ξ), R_b(ξ) tables by
    linear interpolation (as ``np.interp``), the current of (2.39) in the form of
    :func:`battery_current`, or (2.40); no operating limits (the caller checks them). The
    functions are those of :mod:`energy_models.battery_kernel`. Tested equal to
    :meth:`Battery.operate` inside the limits.
    """

    def __init__(self, battery):
        self.battery = battery
        self.q_c = battery.capacity_c
        self.model = battery.model
        self.eff = battery.efficiency
        self._args = (_bk.MODELS.index(battery.model), battery.efficiency) + battery._tables

    def terminal_power(self, current_a, soc):
        """Terminal power P_l [W] drawing current I_b [A] at SoC ξ (inverse of current)."""
        return _bk.soc_terminal_power(current_a, soc, *self._args)

    def current(self, p_l, soc):
        """Battery current I_b [A] for terminal power P_l [W] at SoC ξ."""
        return _bk.soc_current(p_l, soc, *self._args)


def check_battery(values):
    """Cross-parameter rules of the battery (used by the config validator)."""
    if values['vehicle.powertrain'] not in _BATT:
        return
    for v_key, s_key in (('battery.ocv_v', 'battery.ocv_soc'),
                         ('battery.resistance_ohm', 'battery.resistance_soc')):
        ys, xs = values[v_key], values[s_key]
        if len(ys) > 1 and len(xs) != len(ys):
            raise ConfigError(f'{s_key} has {len(xs)} breakpoints but {v_key} has {len(ys)} '
                              'values: a table needs one SoC per value')
        if len(ys) == 1 and xs and len(xs) != 1:
            raise ConfigError(f'{s_key} must be empty (or one value) when {v_key} is a constant')
        if any(b <= a for a, b in zip(xs, xs[1:])):
            raise ConfigError(f'{s_key} = {xs} must increase strictly')
    lo, hi = values['battery.soc_min'], values['battery.soc_max']
    if not lo < hi:
        raise ConfigError(f'battery.soc_min = {lo:g} must be below battery.soc_max = {hi:g}')
    if values['battery.min_voltage_v'] and values['battery.max_voltage_v'] and \
            values['battery.min_voltage_v'] >= values['battery.max_voltage_v']:
        raise ConfigError('battery.min_voltage_v must be below battery.max_voltage_v')
