"""Latest-value cache of node inputs with age limits and receive-rate statistics (ROS-free).

Every input topic of a node stores its latest value with the time it was received (on the
node clock, so ``use_sim_time`` applies). A value is *fresh* while its age is within the
input's limit; a value received "in the future" (the clock jumped back: a bag loop, a sim
restart) is treated as stale, so nothing from before a jump leaks into the new segment.
"""
from dataclasses import dataclass, field
import math


@dataclass
class InputStats:
    """Statistics of one input: counts, last value and time, rate estimate."""

    name: str
    timeout_s: float
    value: float = None
    stamp_s: float = None
    count: int = 0
    rejected: int = 0
    last_rejected: str = ''
    _window: list = field(default_factory=list, repr=False)

    def age_s(self, now_s):
        """Age of the latest value [s] (None when nothing was received)."""
        return None if self.stamp_s is None else now_s - self.stamp_s

    def fresh(self, now_s):
        """Whether the latest value is within its age limit (and not from the future)."""
        age = self.age_s(now_s)
        return age is not None and -1e-9 <= age <= self.timeout_s

    def state(self, now_s):
        """``'missing'`` (never received), ``'stale'`` or ``'fresh'``."""
        if self.stamp_s is None:
            return 'missing'
        return 'fresh' if self.fresh(now_s) else 'stale'


class InputCache:
    """Latest value per named input, each with its own age limit.

    ``rate_window_s`` is the span over which :meth:`rate_hz` counts arrivals.
    """

    def __init__(self, timeouts, rate_window_s=2.0):
        self.inputs = {name: InputStats(name, float(t)) for name, t in timeouts.items()}
        self.rate_window_s = float(rate_window_s)

    def __contains__(self, name):
        return name in self.inputs

    def set_timeout(self, timeout_s, names=None):
        """Change the age limit of ``names`` (default: all inputs)."""
        for name in names or self.inputs:
            self.inputs[name].timeout_s = float(timeout_s)

    def update(self, name, value, now_s):
        """Store ``value`` received at ``now_s``; non-finite values are counted and rejected.

        Returns True when the value was accepted.
        """
        st = self.inputs[name]
        try:
            x = float(value)
        except (TypeError, ValueError):
            x = math.nan
        if not math.isfinite(x):
            st.rejected += 1
            st.last_rejected = f'{value!r}'
            return False
        if st.stamp_s is not None and now_s < st.stamp_s:
            st._window.clear()           # clock jumped back: restart the rate estimate
        st.value, st.stamp_s = x, float(now_s)
        st.count += 1
        st._window.append(float(now_s))
        if len(st._window) > 4096:
            del st._window[:2048]
        return True

    def reject(self, name, reason=''):
        """Count a rejected sample of ``name`` (e.g. a speed the estimator refused)."""
        st = self.inputs[name]
        st.rejected += 1
        st.last_rejected = reason

    def get(self, name, now_s):
        """Latest value of ``name`` if fresh at ``now_s``, else None."""
        st = self.inputs[name]
        t = st.stamp_s                   # InputStats.fresh written out (once per sample)
        if t is None:
            return None
        return st.value if -1e-9 <= now_s - t <= st.timeout_s else None

    def fresh_values(self, now_s, names=None):
        """Dict name -> value of the inputs fresh at ``now_s``."""
        out = {}
        for name in names or self.inputs:
            v = self.get(name, now_s)
            if v is not None:
                out[name] = v
        return out

    def rate_hz(self, name, now_s):
        """Arrival rate of ``name`` over the last ``rate_window_s`` [Hz]."""
        st = self.inputs[name]
        lo = now_s - self.rate_window_s
        st._window[:] = [t for t in st._window if lo < t <= now_s]
        return len(st._window) / self.rate_window_s

    def report(self, now_s):
        """Plain dict per input: state, age, rate, counts (for diagnostics)."""
        out = {}
        for name, st in self.inputs.items():
            age = st.age_s(now_s)
            out[name] = dict(state=st.state(now_s), age_s=age, rate_hz=self.rate_hz(name, now_s),
                             count=st.count, rejected=st.rejected, value=st.value,
                             timeout_s=st.timeout_s, last_rejected=st.last_rejected)
        return out
