"""Batch simulation and the online (one sample at a time) estimator over the same chain.

Both run :meth:`Powertrain.run`: batch on all intervals of a profile (numpy arrays), online on
the one interval each new sample closes as Python floats
(:func:`energy_models.profile.one_interval`; the models take either, see
:mod:`energy_models.elementwise`), carrying the same :class:`PowertrainState`. Results agree
to floating-point round-off (tested).

The online estimator also guards the sample stream, as a vehicle computer or a replayed bag
needs: non-finite, negative or absurd speeds and repeated or out-of-order stamps are rejected
(and counted); a jump in time larger than ``max_gap_s`` either way (a dropout, a bag loop)
restarts integration from the new sample while keeping SoC, gear and the energy totals.
"""
from dataclasses import dataclass, field
import enum
import math

import numpy as np

from .profile import intervals, Intervals, MAX_SPEED_MPS, MAX_STAMP_S, one_interval
from .step_vectors import StepVectors
from .summary import accumulate_one, add_totals, summary as _summary, totals as _totals
from .vehicle import PowertrainState


@dataclass
class SimulationResult:
    """Batch result: per-interval outputs, totals, summary dict and the final state."""

    outputs: dict
    totals: dict
    summary: dict
    state: PowertrainState


def simulate(powertrain, t_s, speed_mps, slope_rad=0.0, *, measured=None, state=None,
             curvature_1pm=None, wind_mps=None):
    """Run ``powertrain`` over a sampled profile (vectorised batch path).

    t_s [s], speed_mps [m/s], slope_rad [rad] (scalar or per sample); ``measured`` maps
    names of :data:`energy_models.profile.MEASURED_SIGNALS` to per-sample arrays (NaN = not
    available); ``state`` the starting state (default: the powertrain's initial state).
    """
    iv = intervals(t_s, speed_mps, slope_rad, measured=measured, curvature_1pm=curvature_1pm,
                   wind_mps=wind_mps)
    state0 = state or powertrain.initial_state()
    out, state1 = powertrain.run(iv, state0)
    tot = _totals(out)
    s = _summary(powertrain, tot, _finite(state0.soc), state=state1)
    return SimulationResult(out, tot, s, state1)


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


class Status(enum.IntEnum):
    """What the online estimator did with a sample."""

    OK = 0              # interval closed and integrated
    FIRST = 1           # first sample of a segment: nothing to integrate yet
    BAD_SPEED = 2       # NaN/inf/negative/absurd speed: sample rejected
    BAD_STAMP = 3       # repeated or slightly out-of-order stamp: sample rejected
    TIME_JUMP = 4       # gap > max_gap_s (or back in time): integration restarted here


_COUNTER = {s: s.name.lower() for s in Status}     # status -> its counter's name
_OK = Status.OK
_INF = math.inf


@dataclass(slots=True)
class StepResult:
    """Outcome of :meth:`OnlineEstimator.step`: status, outputs (floats) or None, message.

    ``outputs``: a mapping name → value (a dict, or on the compiled path the read-only
    :class:`~energy_models.step_vectors.Outputs` view that behaves as one).
    """

    status: Status
    outputs: dict = None
    message: str = ''


@dataclass
class EstimatorState:
    """Everything that must survive a restart: powertrain state, totals, last sample."""

    powertrain: PowertrainState
    totals: dict = field(default_factory=dict)
    soc_initial: float = None
    last_t: float = None
    last_v: float = None
    last_slope: float = 0.0
    counters: dict = field(default_factory=lambda: {s.name.lower(): 0 for s in Status})

    def to_dict(self):
        """JSON-able dict (for the state file)."""
        return dict(powertrain=self.powertrain.to_dict(), totals=dict(self.totals),
                    soc_initial=self.soc_initial, last_t=self.last_t, last_v=self.last_v,
                    last_slope=self.last_slope, counters=dict(self.counters))

    @classmethod
    def from_dict(cls, d, state_cls=PowertrainState):
        """Inverse of :meth:`to_dict`."""
        st = cls(state_cls.from_dict(d.get('powertrain', {})), dict(d.get('totals', {})),
                 d.get('soc_initial'), d.get('last_t'), d.get('last_v'),
                 d.get('last_slope', 0.0))
        st.counters.update(d.get('counters', {}))
        return st


class _FromVectors:
    """A field of :class:`EstimatorState` the online step's vectors may be ahead of.

    While the online step runs on its vectors (:mod:`energy_models.step_vectors`) the
    powertrain state object and the totals dict are built from them when read
    (``StepVectors.read_powertrain`` / ``read_totals``); setting either makes the next step
    load the vectors from the new value (``StepVectors.forget``). The value itself is kept
    in the instance dict under ``'_' + name``.
    """

    def __init__(self, name, doc):
        self.key, self.read, self.__doc__ = '_' + name, 'read_' + name, doc

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        d = obj.__dict__
        vec = d.get('_vec')
        return d[self.key] if vec is None else getattr(vec, self.read)(d)

    def __set__(self, obj, value):
        d = obj.__dict__
        d[self.key] = value
        vec = d.get('_vec')
        if vec is not None:
            vec.forget(self.key)


# after the dataclass is made (a descriptor in the class body would be the fields' default)
EstimatorState.powertrain = _FromVectors('powertrain',
                                         'the powertrain state after the last interval')
EstimatorState.totals = _FromVectors('totals', 'the running totals (summary.accumulate_one)')
_UNSET = object()


class OnlineEstimator:
    """Sample-by-sample estimator: each accepted sample closes one midpoint-rule interval."""

    def __init__(self, powertrain, state=None, *, max_gap_s=5.0, max_speed_mps=MAX_SPEED_MPS):
        self.powertrain = powertrain
        self.max_gap_s = float(max_gap_s)
        self.max_speed_mps = float(max_speed_mps)
        # a finite speed limit keeps the road load (v**2, v**4 terms) in float range
        if not (math.isfinite(self.max_speed_mps) and 0.0 < self.max_speed_mps <= 1e4):
            raise ValueError(f'max_speed_mps = {max_speed_mps!r} is outside (0, 10000] m/s')
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0.0):
            raise ValueError(f'max_gap_s = {max_gap_s!r} must be a positive finite number of s')
        if state is None:
            ps = powertrain.initial_state()
            state = EstimatorState(ps, soc_initial=_finite(ps.soc))
        self.state = state
        self._vec = None            # the compiled path's vectors (energy_models.step_vectors)

    @property
    def powertrain(self):
        """The powertrain stepped; setting one (a runtime change) checks its online key again.

        The powertrain's online key (:mod:`energy_models.step_vectors`: whether its compiled
        kernel covers the configuration, what the vectors are built from) is read at the
        first step and after each setting of this attribute, not per sample: a powertrain
        changed in place (attributes replaced) after it was stepped takes effect here once
        it is set again (``est.powertrain = pt``).
        """
        return self._powertrain

    @powertrain.setter
    def powertrain(self, pt):
        self._powertrain = pt
        self._key = _UNSET          # the online key, read at the next step
        self._ready = None          # the vectors the common case steps on directly

    def _vector_step(self, t0, v0, a0, t, v, alpha):
        """The interval on the compiled path's vectors: its outputs, or None (not available).

        None (the caller runs the powertrain's ``run``) without a compiled online kernel for
        this configuration, or for a state of another class than the kernel's. Once the
        vectors hold the state's values, :attr:`_ready` lets :meth:`step` call them directly
        until something else is set (the state, its powertrain state or totals, the
        powertrain).
        """
        key = self._key
        if key is _UNSET:
            key = self._key = self._powertrain._online_key()
        if key is None:
            return None
        pt = self._powertrain
        vec = self._vec
        if vec is None or vec.spec.key is not key:
            spec = pt._online_spec()
            if spec is None:
                self._key = None
                return None
            vec = self._vec = StepVectors(spec, pt)
        st = self.state
        d = st.__dict__
        if d.get('_vec') is not vec:
            if d.get('_vec') is not None:     # another estimator's vectors: their values first
                st.powertrain, st.totals = st.powertrain, st.totals
            d['_vec'] = vec
            vec.held = vec.totals_held = None
            vec.state_dirty = vec.totals_dirty = False
        if not vec.state_dirty and d['_powertrain'] is not vec.held:
            ps = d['_powertrain']
            if ps.__class__ is not vec.state_cls:
                return None
            vec.base = pt._online_load(vec, ps)
            vec.held = ps
        if not vec.totals_dirty and d['_totals'] is not vec.totals_held:
            if d['_totals'] is None:
                d['_totals'] = {}
            if not vec.load_totals(d['_totals']):
                return None
        self._ready = vec
        return vec.run(t0, v0, a0, t, v, alpha)

    def total(self, name, default=None):
        """One running total, ``name`` of ``state.totals``, without building the totals dict."""
        vec = self._vec
        if vec is not None and vec.totals_dirty and self.state.__dict__.get('_vec') is vec:
            return vec.total(name, default)
        tot = self.state.totals
        return default if tot is None else tot.get(name, default)

    def _count(self, status):
        key = _COUNTER[status]
        self.state.counters[key] = self.state.counters.get(key, 0) + 1

    def _admit(self, t, v, alpha):
        """Guard one sample: (status, message, previous sample (t, v, slope) when OK).

        Updates the last sample and the counters; for a time jump the third element is the
        gap [s] (the caller lets the state rest over it, after integrating what came
        before). Shared by :meth:`step` and :meth:`step_many`, so both treat samples alike.
        """
        st = self.state
        if not (math.isfinite(v) and 0.0 <= v <= self.max_speed_mps):
            self._count(Status.BAD_SPEED)
            return Status.BAD_SPEED, (f'speed {v!r} m/s rejected: allowed '
                                      f'0..{self.max_speed_mps:g}'), None
        if not abs(t) <= MAX_STAMP_S:          # NaN, inf, 1e308: no time stamp
            self._count(Status.BAD_STAMP)
            return Status.BAD_STAMP, (f'stamp {t!r} rejected: not within '
                                      f'±{MAX_STAMP_S:g} s'), None
        prev = (st.last_t, st.last_v, st.last_slope)
        if st.last_t is None:
            st.last_t, st.last_v, st.last_slope = t, v, alpha
            self._count(Status.FIRST)
            return Status.FIRST, 'first sample', None
        dt = t - st.last_t
        if dt > self.max_gap_s or dt < -self.max_gap_s:
            msg = (f'time jump of {dt:+.3f} s (limit {self.max_gap_s:g} s): integration '
                   'restarted, totals kept')
            st.last_t, st.last_v, st.last_slope = t, v, alpha
            self._count(Status.TIME_JUMP)
            return Status.TIME_JUMP, msg, dt
        if dt <= 0:
            self._count(Status.BAD_STAMP)
            return Status.BAD_STAMP, (
                f'stamp {t:.6f} s {"repeated" if dt == 0 else "out of order"} '
                f'(last {st.last_t:.6f} s): sample rejected'), None
        st.last_t, st.last_v, st.last_slope = t, v, alpha
        counters = st.counters          # the common case: _count(Status.OK) inlined
        counters['ok'] = counters.get('ok', 0) + 1
        return Status.OK, '', prev

    def _rest(self, gap_s):
        if gap_s > 0:               # a real pause (not a bag loop): state relaxes at rest
            self.state.powertrain = self.powertrain.rest(self.state.powertrain, gap_s)

    def _integrate(self, iv):
        st = self.state
        out, st.powertrain = self.powertrain.run(iv, st.powertrain)
        st.totals = add_totals(st.totals, _totals(out)) if st.totals else _totals(out)
        return out

    def step(self, t_s, speed_mps, slope_rad=0.0, measured=None):
        """Feed one sample (stamp [s], speed [m/s], slope [rad]; measured name -> value).

        Returns a :class:`StepResult`; outputs are the chain's values on the closed interval
        as floats. A non-finite slope is treated as 0 (the caller flags a missing slope).
        """
        t = t_s if t_s.__class__ is float else float(t_s)
        v = speed_mps if speed_mps.__class__ is float else float(speed_mps)
        if slope_rad.__class__ is not float:
            slope_rad = float(slope_rad) if slope_rad is not None else 0.0
        alpha = slope_rad if math.isfinite(slope_rad) else 0.0
        st = self.state
        t0 = st.last_t
        # the common case (finite speed in range, stamp in order within the gap) as _admit
        # would decide it, without its call and tuple; anything else goes through _admit
        if t0 is not None and 0.0 <= v <= self.max_speed_mps and v < _INF \
                and 0.0 < t - t0 <= self.max_gap_s and -MAX_STAMP_S <= t <= MAX_STAMP_S:
            v0, a0 = st.last_v, st.last_slope
            st.last_t, st.last_v, st.last_slope = t, v, alpha
            counters = st.counters
            counters['ok'] = counters.get('ok', 0) + 1
        else:
            status, msg, prev = self._admit(t, v, alpha)
            if status is not Status.OK:     # _admit returns the members themselves
                if status is Status.TIME_JUMP:
                    self._rest(prev)
                return StepResult(status, None, msg)
            t0, v0, a0 = prev
        meas = {k: float(x) for k, x in measured.items() if x is not None} \
            if measured else None
        if not meas:            # the compiled path on preallocated vectors, when there is one
            vec = self._ready   # the common case: the vectors ahead of the state they hold
            if vec is not None and vec.state_dirty and vec.totals_dirty and \
                    st.__dict__.get('_vec') is vec:
                return StepResult(_OK, vec.run(t0, v0, a0, t, v, alpha), '')
            x = self._vector_step(t0, v0, a0, t, v, alpha)
            if x is not None:
                return StepResult(_OK, x, '')
        # the chain of the batch path on Python floats (energy_models.elementwise)
        x, st.powertrain = self.powertrain.run(one_interval(t0, v0, a0, t, v, alpha, meas),
                                               st.powertrain)
        if st.totals is None:
            st.totals = {}
        accumulate_one(st.totals, x)
        return StepResult(_OK, x, '')

    def step_many(self, t_s, speed_mps, slope_rad=None, measured=None):
        """Feed several samples at once: the same result as :meth:`step` on each in turn.

        Samples are guarded one by one (as :meth:`step` does; all at once when every one
        of them passes), then the chain runs vectorised over each run of accepted intervals
        (runs split where the state changes at rest over a time jump). For high-rate inputs
        and catch-up after a backlog.
        Returns (statuses as int8 array per sample, outputs: dict of arrays over the samples
        with status OK, in order).
        """
        t = np.asarray(t_s, dtype=float)
        v = np.asarray(speed_mps, dtype=float)
        n = len(t)
        alpha = np.zeros(n) if slope_rad is None else np.asarray(slope_rad, dtype=float)
        alpha = np.where(np.isfinite(alpha), alpha, 0.0)
        measured = {k: np.asarray(a, dtype=float) for k, a in (measured or {}).items()}
        st = self.state
        if n and st.last_t is not None:          # the common case: every sample is fine
            t0 = np.concatenate(([st.last_t], t[:-1]))
            dt = t - t0
            if ((dt > 0) & (dt <= self.max_gap_s)).all() and (np.abs(t) <= MAX_STAMP_S).all() \
                    and ((v >= 0) & (v <= self.max_speed_mps)).all():
                v0 = np.concatenate(([st.last_v], v[:-1]))
                a0 = np.concatenate(([st.last_slope], alpha[:-1]))
                st.last_t, st.last_v, st.last_slope = t[-1].item(), v[-1].item(), \
                    alpha[-1].item()
                st.counters['ok'] = st.counters.get('ok', 0) + n
                return np.full(n, Status.OK, dtype=np.int8), self._integrate(Intervals(
                    t_s=t, dt_s=dt, speed_mps=0.5 * (v0 + v), accel_mps2=(v - v0) / dt,
                    slope_rad=0.5 * (a0 + alpha), measured=measured))
        statuses = np.empty(n, dtype=np.int8)
        pieces, run = [], []         # run: (sample index, previous sample) of OK samples

        def flush():
            if run:
                idx = np.array([k for k, _ in run])
                t0, v0, a0 = np.array([p for _, p in run]).T
                dt = t[idx] - t0
                pieces.append(self._integrate(Intervals(
                    t_s=t[idx], dt_s=dt, speed_mps=0.5 * (v0 + v[idx]),
                    accel_mps2=(v[idx] - v0) / dt, slope_rad=0.5 * (a0 + alpha[idx]),
                    measured={key: a[idx] for key, a in measured.items()})))
                run.clear()

        for k, (tk, vk, ak) in enumerate(zip(t.tolist(), v.tolist(), alpha.tolist())):
            status, _, prev = self._admit(tk, vk, ak)
            statuses[k] = status
            if status == Status.OK:
                run.append((k, prev))
            elif status == Status.TIME_JUMP:
                flush()             # integrate what came before, then rest over the gap
                self._rest(prev)
        flush()
        if not pieces:
            return statuses, {}
        if len(pieces) == 1:
            return statuses, pieces[0]
        return statuses, {key: np.concatenate([p[key] for p in pieces]) for key in pieces[0]}

    def summary(self):
        """Summary of everything integrated so far (same keys as the batch summary)."""
        st = self.state
        return _summary(self.powertrain, st.totals or {}, st.soc_initial, state=st.powertrain)

    def reset_totals(self):
        """Clear energy totals and counters (SoC, gear and the last sample are kept)."""
        st = self.state
        st.totals = {}
        st.soc_initial = _finite(st.powertrain.soc)
        st.counters = {s.name.lower(): 0 for s in Status}
