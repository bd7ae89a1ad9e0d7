"""Energy management of hybrids: ECMS (2.53)-(2.54) and the adaptive ζ estimator (A-ECMS).

At each interval the strategy picks one candidate operating point (a column of a candidate
grid: column 0 is engine off, columns 1.. are engine on) by minimising the Hamiltonian
H = P_f + ζ P_b (2.54) over the feasible candidates (2.53). The grid itself (P_f and P_b for
every candidate on every interval) is computed by :mod:`energy_models.hybrid` vectorised over
intervals × candidates; what remains sequential is cheap and runs here on plain floats:

- the equivalence factor ζ(t) of the adaptive ECMS, regulated from the SoC deviation
  e = ξ_ref − ξ_b: a continuous PI law ζ = ζ_base + k_p e + k_i ∫e dt, bounded to
  [ζ_min, ζ_max] with conditional-integration anti-windup, and/or the periodic discrete update
  ζ_base ← ½(ζ_base + ζ_base,prev) + k_d e every T seconds (Musardo et al., 2005);
- an optional SoC-penalty multiplier p(ξ) = 1 − ((ξ − ξ_ref)/(½ window))^a (a odd), so
  H = P_f + p ζ P_b (Paganelli et al., 2002);
- the SoC window (candidates that would leave [ξ_min, ξ_max] are excluded, checked with the
  exact battery model at the current SoC when close to a bound);
- engine start cost (equivalent fuel energy per start, added to H of the engine-on
  candidates as E_start / max(Δt, horizon) while the engine is off), optionally a stop
  hysteresis while driving (a running engine stops in traction only if engine off wins by
  a share of that penalty), minimum on and off times, and forced-on intervals;
- an optional kinetic-energy term in the SoC reference, ξ_ref − f ½ m_t v²/(Q_b V_b0), which
  keeps room in the battery for the regenerative braking still to come;
- the SoC recursion (2.41) with the battery model of :mod:`energy_models.battery`.

The same loop serves the batch path (all intervals of a cycle) and the online estimator (one
interval per call), so the two agree to round-off.
"""
from dataclasses import dataclass
import functools
import math
import threading

import numpy as np

from . import ems_kernel as _k
from .params import ConfigError, FLOAT, INT, Param, STR

_HEV = ('hev_parallel', 'hev_series')

PARAMETERS = (
    Param('ems.strategy', STR, 'aecms', choices=('aecms', 'ecms'),
          description='adaptive ECMS (ζ regulated from SoC) or ECMS with constant ζ = '
                      'ems.zeta_init (e.g. the offline ζ*)', runtime=True),
    Param('ems.adaptation', STR, 'pi', choices=('pi', 'discrete', 'pi+discrete'),
          description='adaptive ζ law: continuous PI, periodic discrete update, or both',
          runtime=True),
    Param('ems.zeta_init', FLOAT, 2.5, '-', 0.0, 20.0,
          'initial (or, for ems.strategy=ecms, constant) equivalence factor ζ'),
    Param('ems.zeta_min', FLOAT, 0.5, '-', 0.0, 20.0, 'lower bound of ζ(t)', runtime=True),
    Param('ems.zeta_max', FLOAT, 8.0, '-', 0.0, 50.0, 'upper bound of ζ(t)', runtime=True),
    Param('ems.kp', FLOAT, 10.0, '1', 0.0, 1000.0,
          'proportional gain of the PI ζ law [ζ per unit SoC deviation]', runtime=True),
    Param('ems.ki', FLOAT, 0.05, '1/s', 0.0, 100.0,
          'integral gain of the PI ζ law [ζ per unit SoC deviation per second]',
          runtime=True),
    Param('ems.discrete_period_s', FLOAT, 60.0, 's', 1.0, 36000.0,
          'period T of the discrete ζ update', runtime=True),
    Param('ems.discrete_gain', FLOAT, 5.0, '1', 0.0, 1000.0,
          'gain k_d of the discrete ζ update [ζ per unit SoC deviation]', runtime=True),
    Param('ems.soc_target', FLOAT, 0.6, '-', 0.0, 1.0,
          'SoC target ξ_ref of charge-sustaining operation (CD→CS plug-in: the CS level)',
          runtime=True),
    Param('ems.soc_reference', STR, 'constant', choices=('constant', 'blended'),
          description='SoC reference: constant ems.soc_target, or blended (plug-in): falling '
                      'linearly with distance from ems.blended_soc_start to ems.soc_target '
                      'over ems.blended_distance_m'),
    Param('ems.blended_soc_start', FLOAT, 0.9, '-', 0.0, 1.0,
          'blended plug-in reference: SoC reference at distance 0'),
    Param('ems.blended_distance_m', FLOAT, 50000.0, 'm', 1.0, 1e7,
          'blended plug-in reference: distance over which the reference falls to the target'),
    Param('ems.kinetic_reference_factor', FLOAT, 0.0, '-', 0.0, 1.0,
          'lower the SoC reference by this share of the kinetic energy ½ m_t v² (as SoC): room '
          'for the regenerative braking still to come; 0 = off', runtime=True),
    Param('ems.soc_penalty_exponent', INT, 0, '-', 0, 15,
          'odd exponent a of the SoC penalty multiplier p = 1 - x^a; 0 = off', runtime=True),
    Param('ems.n_candidates', INT, 25, '-', 2, 400,
          'engine-on candidates per interval (grid over engine torque / APU power)'),
    Param('ems.engine_start_energy_j', FLOAT, 0.0, 'J', 0.0, 1e6,
          'equivalent fuel energy of one engine start (burned on the start interval)'),
    Param('ems.start_penalty_horizon_s', FLOAT, 0.0, 's', 0.0, 600.0,
          'the start energy enters H spread over this time (E_start / max(Δt, horizon)): '
          'the engine, once started, runs for a while; 0 = one interval', runtime=True),
    Param('ems.traction_stop_margin', FLOAT, 0.0, '-', 0.0, 5.0,
          'stop hysteresis: while the wheels draw traction power a running engine stops only '
          'if engine off beats engine on in H by this fraction of the start penalty '
          'E_start / max(Δt, horizon) (a stop while driving is usually followed by a restart); '
          'braking and standstill stop at once; 0 = off', runtime=True),
    Param('ems.min_on_time_s', FLOAT, 0.0, 's', 0.0, 600.0,
          'minimum engine on time once started', runtime=True),
    Param('ems.min_off_time_s', FLOAT, 0.0, 's', 0.0, 600.0,
          'minimum engine off time once stopped (unless needed for traction)', runtime=True),
    Param('ems.battery_model_soc', FLOAT, 0.0, '-', 0.0, 1.0,
          'SoC at which the EMS evaluates V_b0 and R_b for ranking candidates; 0 = '
          'ems.soc_target (the battery itself is always simulated at its true SoC)',
          allow_zero=True),
)


@dataclass(frozen=True)
class EmsParams:
    """The EMS settings of a config (see :data:`PARAMETERS`)."""

    strategy: str = 'aecms'
    adaptation: str = 'pi'
    zeta_init: float = 2.5
    zeta_min: float = 0.5
    zeta_max: float = 8.0
    kp: float = 10.0
    ki: float = 0.05
    discrete_period_s: float = 60.0
    discrete_gain: float = 5.0
    soc_target: float = 0.6
    soc_reference: str = 'constant'
    blended_soc_start: float = 0.9
    blended_distance_m: float = 50000.0
    kinetic_reference_factor: float = 0.0
    soc_penalty_exponent: int = 0
    n_candidates: int = 25
    engine_start_energy_j: float = 0.0
    start_penalty_horizon_s: float = 0.0
    traction_stop_margin: float = 0.0
    min_on_time_s: float = 0.0
    min_off_time_s: float = 0.0
    battery_model_soc: float = 0.0

    @classmethod
    def from_config(cls, cfg):
        """Build from a validated config."""
        s = cfg.section('ems')
        return cls(**{k: s[k] for k in cls.__dataclass_fields__})

    @property
    def nominal_soc(self):
        """SoC at which candidates are ranked (V_b0, R_b of the EMS's battery model)."""
        return self.battery_model_soc or self.soc_target


def soc_reference(params, distance_m):
    """SoC reference ξ_ref: constant target, or the blended plug-in ramp over distance."""
    if params.soc_reference == 'blended':
        x = min(distance_m / params.blended_distance_m, 1.0)
        return params.blended_soc_start + (params.soc_target - params.blended_soc_start) * x
    return params.soc_target


def soc_penalty(soc, soc_ref, soc_min, soc_max, exponent):
    """SoC penalty multiplier p(ξ) = 1 − x^a, x = (ξ − ξ_ref)/(½(ξ_max − ξ_min)); 1 if a = 0."""
    if not exponent:
        return 1.0
    x = (soc - soc_ref) / (0.5 * (soc_max - soc_min))
    return 1.0 - x ** exponent


def hamiltonian(fuel_power_w, battery_power_w, zeta):
    """H = P_f + ζ P_b [W] (2.54), vectorised over candidates (and intervals)."""
    return np.asarray(fuel_power_w) + zeta * np.asarray(battery_power_w)


@dataclass(frozen=True)
class ZetaState:
    """State of the adaptive ζ estimator."""

    zeta: float                  # last ζ(t) applied
    base: float                  # ζ_base (moved by the discrete update)
    base_prev: float             # previous ζ_base (the discrete update averages the two)
    integral: float = 0.0        # ∫ e dt of the PI law [s]
    since_update_s: float = 0.0  # time since the last discrete update [s]


def zeta_update(zs, params, soc, soc_ref, dt_s):
    """One step of the adaptive ζ estimator; returns the new :class:`ZetaState`.

    PI: ζ = clip(ζ_base + k_p e + k_i ∫e dt, ζ_min, ζ_max), e = ξ_ref − ξ; the integral
    is frozen while ζ is saturated and e pushes further into saturation (anti-windup).
    Discrete (every T): ζ_base ← clip(½(ζ_base + ζ_base,prev) + k_d e). With
    ``strategy='ecms'`` ζ stays at ζ_init.
    """
    if params.strategy == 'ecms':
        return ZetaState(params.zeta_init, params.zeta_init, params.zeta_init)
    z, base, prev, integ, since = zs.zeta, zs.base, zs.base_prev, zs.integral, zs.since_update_s
    zmin, zmax = params.zeta_min, params.zeta_max
    e = soc_ref - soc
    if params.adaptation != 'pi':
        since += dt_s
        if since >= params.discrete_period_s:
            since -= params.discrete_period_s
            new = 0.5 * (base + prev) + params.discrete_gain * e
            prev, base = base, min(max(new, zmin), zmax)
        z = base
    if params.adaptation != 'discrete':
        trial = integ + e * dt_s
        raw = base + params.kp * e + params.ki * trial
        if not ((raw > zmax and e > 0) or (raw < zmin and e < 0)):
            integ = trial
        z = min(max(base + params.kp * e + params.ki * integ, zmin), zmax)
    return ZetaState(z, base, prev, integ, since)


class ZetaEstimator:
    """Stateful adaptive-ζ estimator (the online piece): ``step(soc, dt)`` → ζ(t).

    Wraps :func:`zeta_update` with its :class:`ZetaState`; the state saves and restores
    with :meth:`to_dict` / :meth:`from_dict`. The hybrid chains run the same law inside
    :func:`run_ems`.
    """

    def __init__(self, params, state=None):
        self.params = params
        z = params.zeta_init
        self.state = state or ZetaState(z, z, z)

    def step(self, soc, dt_s, soc_ref=None):
        """Advance by one interval of ``dt_s`` at SoC ``soc``; returns ζ(t)."""
        ref = self.params.soc_target if soc_ref is None else soc_ref
        self.state = zeta_update(self.state, self.params, soc, ref, dt_s)
        return self.state.zeta

    def to_dict(self):
        """JSON-able state."""
        return dict(zip(('zeta', 'base', 'base_prev', 'integral', 'since_update_s'),
                        (self.state.zeta, self.state.base, self.state.base_prev,
                         self.state.integral, self.state.since_update_s)))

    @classmethod
    def from_dict(cls, params, d):
        """Inverse of :meth:`to_dict`."""
        return cls(params, ZetaState(**d))


def electrochemical_power(battery, terminal_power_w, soc):
    """P_b [W] for terminal powers P_l at a SoC, unclipped (2.39)/(2.40), vectorised."""
    return battery.electrochemical_power(terminal_power_w, soc)


@dataclass
class Grid:
    """Candidate grid of one run (n intervals × K candidates; column 0 = engine off).

    fuel_power_w: P_f per candidate, +inf where infeasible; battery_power_w: P_b at the EMS's
    nominal battery point; terminal_power_w: P_l; dsoc_nominal: ΔSoC per candidate with the
    nominal model; forced_on: intervals where the engine must run; dt_s, speed_mps;
    soc_ref_offset: per-interval shift of the SoC reference (kinetic-energy term), or None;
    measured_terminal_power_w / measured_engine_on: where the operating point was measured
    (finite P_l), the EMS does not decide: the measured point drives SoC, timers and ζ;
    traction: intervals where the wheels draw power (v > 0, F_w > 0), or None.
    """

    fuel_power_w: np.ndarray
    battery_power_w: np.ndarray
    terminal_power_w: np.ndarray
    dsoc_nominal: np.ndarray
    forced_on: np.ndarray
    dt_s: np.ndarray
    speed_mps: np.ndarray
    soc_ref_offset: np.ndarray = None
    measured_terminal_power_w: np.ndarray = None
    measured_engine_on: np.ndarray = None
    traction: np.ndarray = None


@dataclass(frozen=True)
class LoopState:
    """Sequential state of the EMS loop (floats, so it serialises as it is)."""

    soc: float
    zeta: ZetaState
    engine_on: bool = False
    on_time_s: float = 0.0
    off_time_s: float = 1e9
    starts: int = 0
    distance_m: float = 0.0


def run_ems(grid, params, battery, soc_window, state, use_numba=None):
    """Sequential ECMS / A-ECMS over a candidate :class:`Grid` (2.53)-(2.54).

    Returns (choice index per interval, dict of per-interval arrays: soc_start, soc,
    equivalence_factor, soc_reference, engine_on, engine_start, and the final
    :class:`LoopState`). The loop is :func:`energy_models.ems_kernel.ems_loop` (the ζ law of
    :func:`zeta_update` inlined on floats, tested against it), compiled by Numba when it is
    installed; ``use_numba=False`` forces the Python loop (same results).
    """
    choice, out, st = run_ems_vector(grid, params, battery, soc_window,
                                     _state_vector(params, state), use_numba)
    return choice, out, _final_state(st)


def run_ems_vector(grid, params, battery, soc_window, st, use_numba=None):
    """:func:`run_ems` on the loop's state vector ``st`` (:func:`state_vector`).

    Returns (choice, outputs, the final state vector as a list); for one interval
    (floats and a row of candidates) the choice and outputs are plain numbers.
    """
    one = not hasattr(grid.dt_s, '__len__')     # one interval: floats and rows of K
    if one:
        return _run_one(grid, params, battery, soc_window, st, use_numba)
    n = len(grid.dt_s)
    pf = grid.fuel_power_w
    pb = grid.battery_power_w
    pf_on, pb_on = pf[:, 1:], pb[:, 1:]
    on_ok = np.isfinite(pf_on).any(axis=1)
    loop, arrays = _k.kernel(use_numba)
    if loop is None:
        raise RuntimeError('use_numba=True but Numba is not available')
    if arrays:                  # compiled: the argmin over equal candidates costs nothing
        same = np.zeros(n, dtype=bool)
    else:   # rows whose engine-on candidates are all the same (standstill, braking): no argmin
        same = ((pf_on == pf_on[:, :1]) | (np.isinf(pf_on) & np.isinf(pf_on[:, :1]))).all(
            axis=1) & (pb_on == pb_on[:, :1]).all(axis=1)
    ds_lo = 1.2 * grid.dsoc_nominal.min(axis=1)
    ds_hi = 1.2 * grid.dsoc_nominal.max(axis=1)
    start_j = params.engine_start_energy_j
    stop_j = params.traction_stop_margin * start_j
    use_trac = bool(stop_j) and grid.traction is not None
    use_offs = grid.soc_ref_offset is not None and bool(params.kinetic_reference_factor)
    meas = grid.measured_terminal_power_w
    use_meas = meas is not None and bool(np.isfinite(meas).any())
    par, flags, tables = _loop_constants(params, battery, soc_window, use_trac, use_offs,
                                         use_meas)
    st = np.array(st, dtype=float)
    zeros = np.zeros(n, dtype=bool)
    c = np.ascontiguousarray         # one array layout: one compiled signature
    rows = (c(pf, dtype=float), c(pb, dtype=float), c(grid.terminal_power_w, dtype=float),
            ds_lo, ds_hi, c(grid.dt_s, dtype=float), c(grid.speed_mps, dtype=float),
            c(grid.forced_on, dtype=bool), on_ok, same,
            c(grid.traction, dtype=bool) if use_trac else zeros,
            c(grid.soc_ref_offset, dtype=float) if use_offs else np.zeros(n),
            c(meas, dtype=float) if use_meas else np.zeros(n),
            c(grid.measured_engine_on, dtype=bool) if use_meas else zeros,
            par, flags)
    outs = (np.zeros(n, dtype=np.int64), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
            np.zeros(n, dtype=bool), np.full(n, math.nan))
    if arrays:
        loop(*rows, *tables, st, *outs)
    else:                       # the Python loop: on lists (floats index faster)
        args = [a.tolist() for a in rows + tables]
        out_l = [a.tolist() for a in outs]
        st_l = st.tolist()
        loop(*args, st_l, *out_l)
        st = st_l
        outs = tuple(np.array(a, dtype=o.dtype) for a, o in zip(out_l, outs))
    choice, soc_start, soc_end, zeta_out, ref_out, start_out, cap_out = outs
    final = st.tolist() if arrays else st
    loop_out = dict(soc_start=soc_start, soc=soc_end, equivalence_factor=zeta_out,
                    soc_reference=ref_out, engine_on=choice > 0, engine_start=start_out,
                    terminal_power_cap_w=cap_out)
    return choice, loop_out, final


def state_vector(params, soc, zeta, engine_on, on_time_s, off_time_s, starts, distance_m):
    """The loop's state vector (a list, indices ``ems_kernel.S_*``).

    ``zeta``: the five floats of a :class:`ZetaState` (ignored with ``strategy='ecms'``:
    ζ stays at ζ_init).
    """
    z = list(zeta) if params.strategy != 'ecms' else [params.zeta_init] * 3 + [0.0, 0.0]
    return [float(soc)] + [float(x) for x in z] + [
        1.0 if engine_on else 0.0, float(on_time_s), float(off_time_s), float(starts),
        float(distance_m)]


def _state_vector(params, state):
    """:func:`state_vector` of a :class:`LoopState`."""
    zs = state.zeta
    return state_vector(params, state.soc, (zs.zeta, zs.base, zs.base_prev, zs.integral,
                                            zs.since_update_s), state.engine_on,
                        state.on_time_s, state.off_time_s, state.starts, state.distance_m)


def _final_state(st):
    """The :class:`LoopState` of a state vector."""
    return LoopState(float(st[0]), ZetaState(float(st[1]), float(st[2]), float(st[3]),
                                             float(st[4]), float(st[5])),
                     bool(st[6] > 0.5), float(st[7]), float(st[8]), int(st[9]), float(st[10]))


class _OneBuffers:
    """Preallocated one-interval inputs and outputs of the compiled loop (reused, per thread).

    The online step runs :func:`run_ems` on one interval per sample; building some twenty
    one-element arrays per call cost more than the loop itself.
    """

    def __init__(self):
        z = np.zeros
        # one-element views of two arrays, so one assignment fills the floats, one the flags
        self.floats, self.flags = z(6), z(5, dtype=bool)
        self.ds_lo, self.ds_hi, self.dts, self.vs, self.offs, self.meas = (
            self.floats[i:i + 1] for i in range(6))
        self.forced, self.on_ok, self.trac, self.meas_on, self.same = (
            self.flags[i:i + 1] for i in range(5))      # same: always False
        self.st = z(11)
        self.iv, self.res = z(7), z(7)        # ems_kernel.ems_one's inputs and outputs
        self.outs = (z(1, dtype=np.int64), z(1), z(1), z(1), z(1), z(1, dtype=bool),
                     np.full(1, math.nan))


_ONE = threading.local()


def _run_one(grid, params, battery, soc_window, st, use_numba):
    """:func:`run_ems_vector` on one interval (floats, rows of K candidates): the same loop.

    Returns (choice, dict of floats, final state vector).
    """
    loop, arrays = _k.kernel(use_numba)
    if loop is None:
        raise RuntimeError('use_numba=True but Numba is not available')
    start_j = params.engine_start_energy_j
    use_trac = bool(params.traction_stop_margin * start_j) and grid.traction is not None
    use_offs = grid.soc_ref_offset is not None and bool(params.kinetic_reference_factor)
    meas = grid.measured_terminal_power_w
    use_meas = meas is not None and math.isfinite(meas)
    par, flags, tables = _loop_constants(params, battery, soc_window, use_trac, use_offs,
                                         use_meas)
    trac = bool(grid.traction) if use_trac else False
    offs = float(grid.soc_ref_offset) if use_offs else 0.0
    meas_pl = float(meas) if use_meas else 0.0
    meas_on = bool(grid.measured_engine_on) if use_meas else False
    one = _k.compiled_one() if arrays else None
    if one is not None:         # one compiled call: the row minima are taken inside
        b = getattr(_ONE, 'buffers', None)
        if b is None:
            b = _ONE.buffers = _OneBuffers()
        c = np.ascontiguousarray
        b.iv[:] = (grid.dt_s, grid.speed_mps, grid.forced_on, trac, offs, meas_pl, meas_on)
        b.st[:] = st
        one(c(grid.fuel_power_w, dtype=float), c(grid.battery_power_w, dtype=float),
            c(grid.terminal_power_w, dtype=float), c(grid.dsoc_nominal, dtype=float), b.iv,
            par, flags, *tables, b.st, b.res)
        st = b.st.tolist()
        res = b.res.tolist()
        res[0], res[5] = int(res[0]), res[5] > 0.5
        choice, soc_start, soc_end, zeta, ref, start, cap = res
        return choice, dict(soc_start=soc_start, soc=soc_end, equivalence_factor=zeta,
                            soc_reference=ref, engine_on=choice > 0, engine_start=start,
                            terminal_power_cap_w=cap), st
    pf = np.asarray(grid.fuel_power_w, dtype=float)
    pb = np.asarray(grid.battery_power_w, dtype=float)
    pl = np.asarray(grid.terminal_power_w, dtype=float)
    ds = np.asarray(grid.dsoc_nominal, dtype=float)
    row = pf.tolist()
    on_ok = min(row[1:]) < math.inf         # some engine-on candidate is feasible
    ds_row = ds.tolist()
    ds_lo, ds_hi = 1.2 * min(ds_row), 1.2 * max(ds_row)
    if arrays:
        b = getattr(_ONE, 'buffers', None)
        if b is None:
            b = _ONE.buffers = _OneBuffers()
        b.floats[:] = (ds_lo, ds_hi, grid.dt_s, grid.speed_mps, offs, meas_pl)
        b.flags[:4] = (grid.forced_on, on_ok, trac, meas_on)
        b.st[:] = st
        outs = b.outs
        outs[5][0], outs[6][0] = False, math.nan
        loop(pf[None], pb[None], pl[None], b.ds_lo, b.ds_hi, b.dts, b.vs, b.forced, b.on_ok,
             b.same, b.trac, b.offs, b.meas, b.meas_on, par, flags, *tables, b.st, *outs)
        st = b.st.tolist()
        res = [a.item() for a in outs]
    else:                       # the Python loop on lists
        res = [[0], [0.0], [0.0], [0.0], [0.0], [False], [math.nan]]
        st = list(st)
        loop([row], [pb.tolist()], [pl.tolist()], [ds_lo], [ds_hi], [float(grid.dt_s)],
             [float(grid.speed_mps)], [bool(grid.forced_on)], [on_ok], [False], [trac], [offs],
             [meas_pl], [meas_on], par.tolist(), flags.tolist(),
             *(t.tolist() for t in tables), st, *res)
        res = [r[0] for r in res]
    choice, soc_start, soc_end, zeta, ref, start, cap = res
    return choice, dict(soc_start=soc_start, soc=soc_end, equivalence_factor=zeta,
                        soc_reference=ref, engine_on=choice > 0, engine_start=bool(start),
                        terminal_power_cap_w=cap), st


def _loop_constants(params, battery, soc_window, use_trac, use_offs, use_meas):
    """:func:`_loop_constants_of` looked up by the identity of the configuration objects.

    An online step calls this per sample: hashing the two dataclasses (tables included)
    cost more than the look-up; the entry keeps its objects, so an identity is never reused
    for another configuration while it is cached.
    """
    key = (id(params), id(battery), soc_window, use_trac, use_offs, use_meas)
    hit = _CONSTANTS.get(key)
    if hit is None or hit[0] is not params or hit[1] is not battery:
        if len(_CONSTANTS) >= 64:
            _CONSTANTS.clear()
        hit = _CONSTANTS[key] = (params, battery, _loop_constants_of(
            params, battery, soc_window, use_trac, use_offs, use_meas))
    return hit[2]


_CONSTANTS = {}


@functools.lru_cache(maxsize=64)
def _loop_constants_of(params, battery, soc_window, use_trac, use_offs, use_meas):
    """Parameter and flag vectors and the battery tables of :func:`run_ems` (per config).

    They depend on the configuration only, so one online step after another reuses them
    (read-only for the loop).
    """
    adaptive = params.strategy != 'ecms'
    start_j = params.engine_start_energy_j
    stop_j = params.traction_stop_margin * start_j
    soc_min, soc_max = soc_window
    par = np.array([soc_min, soc_max, battery.capacity_c, start_j,
                    params.start_penalty_horizon_s, params.min_on_time_s,
                    params.min_off_time_s, stop_j, float(params.soc_penalty_exponent),
                    params.zeta_min, params.zeta_max, params.kp, params.ki,
                    params.discrete_period_s, params.discrete_gain, params.soc_target,
                    params.kinetic_reference_factor, params.blended_soc_start,
                    params.blended_distance_m, params.zeta_init, battery.efficiency])
    flags = np.array([adaptive, adaptive and params.adaptation != 'pi',
                      adaptive and params.adaptation != 'discrete',
                      params.soc_reference == 'blended', use_trac, use_offs, use_meas,
                      _k.BATTERY_MODELS.index(battery.model)], dtype=np.int64)
    tables = tuple(np.asarray(x, dtype=float) for x in (
        battery.ocv_soc, battery.ocv_v, battery.r_soc, battery.r_ohm))
    return par, flags, tables


def check_ems(values):
    """Cross-parameter rules of the EMS (used by the config validator)."""
    if values['vehicle.powertrain'] not in _HEV:
        return
    if not values['ems.zeta_min'] <= values['ems.zeta_init'] <= values['ems.zeta_max']:
        raise ConfigError(f"ems.zeta_init = {values['ems.zeta_init']:g} must lie within "
                          f"[ems.zeta_min, ems.zeta_max] = [{values['ems.zeta_min']:g}, "
                          f"{values['ems.zeta_max']:g}]")
    lo, hi = values['battery.soc_min'], values['battery.soc_max']
    for key in ('ems.soc_target',) + (('ems.blended_soc_start',)
                                      if values['ems.soc_reference'] == 'blended' else ()):
        if not lo <= values[key] <= hi:
            raise ConfigError(f'{key} = {values[key]:g} must lie within the SoC window '
                              f'[battery.soc_min, battery.soc_max] = [{lo:g}, {hi:g}]')
    a = values['ems.soc_penalty_exponent']
    if a and a % 2 == 0:
        raise ConfigError(f'ems.soc_penalty_exponent = {a} must be odd (or 0 = off)')
