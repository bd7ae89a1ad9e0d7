"""Per-sample timings inside the node (or relay) process of a latency run (benchmark only).

``bench_node_latency.py --trace`` runs every node under test through :func:`install`: the
executor's waits, the callbacks it dispatches, the speed callback (with the middleware's
reception stamp of the speed message), the model step, every publish, the timers and the
garbage collector are stamped on the system clock (``time.time_ns``, the clock of the DDS
stamps the driver and the receiver keep), into flat lists of ints (nothing GC-tracked is
allocated per event), and written as npz at exit. :func:`breakdown` joins them with the
driver's send stamps and the receiver's stamps, sample by sample: input hop, wake-up,
executor dispatch, callback up to the step, the step, the publishes, output hop; and
:func:`tail` summarises the slowest samples against the median.

Not product code: the node is wrapped from the outside (attributes of its publishers,
subscription, timers and executor), nothing in ``nodes/`` knows about it.
"""
import atexit
import gc
import time

import numpy as np

ENV = 'VE_NODE_TRACE'          # npz path: trace the node of this process
KIND_CODES = {'timer': 1, 'speed': 2, 'subscription': 3, 'service': 4, 'guard': 5,
              'waitable': 6, 'client': 7, 'other': 0}


class Trace:
    """Flat lists of system-clock stamps [ns], written to ``path`` by :meth:`save`."""

    def __init__(self, path):
        self.path = path
        self.lists = {k: [] for k in (
            'wait_ret', 'wait_call', 'dispatch_t', 'dispatch_kind',
            'cb_rx', 'cb_src', 'cb_in', 'cb_out', 'cb_stamp',
            'step_in', 'step_out', 'step_cb',
            'pub_t', 'pub_topic', 'pub_cb', 'pub_dur',
            'timer_in', 'timer_out', 'timer_id',
            'gc_start', 'gc_stop', 'gc_gen', 'gc_collected')}
        self.topics = []
        self.n_cb = 0

    def save(self):
        """Write the lists as npz arrays (int64) plus the topic names."""
        out = {k: np.asarray(v, dtype=np.int64) for k, v in self.lists.items()}
        out['topics'] = np.asarray(self.topics or [''])
        np.savez(self.path, **out)


def _wrap_waitset(trace):
    """Make rclpy's executors build wait sets whose ``wait`` is stamped (call and return)."""
    import rclpy.executors as ex
    real = ex._rclpy
    call, ret = trace.lists['wait_call'].append, trace.lists['wait_ret'].append
    clock = time.time_ns

    class _WaitSet:
        __slots__ = ('_ws',)

        def __init__(self, *args):
            self._ws = real.WaitSet(*args)

        def wait(self, timeout):
            call(clock())
            try:
                return self._ws.wait(timeout)
            finally:
                ret(clock())

        def __getattr__(self, name):
            return getattr(self._ws, name)

    class _Proxy:
        WaitSet = _WaitSet

        def __getattr__(self, name):
            return getattr(real, name)

    ex._rclpy = _Proxy()


def _wrap_dispatch(trace, executor, speed_sub):
    """Stamp every callback the executor hands out, with what kind of entity it is."""
    from rclpy.subscription import Subscription
    from rclpy.timer import Timer
    from rclpy.service import Service
    from rclpy.guard_condition import GuardCondition
    t_list, k_list = trace.lists['dispatch_t'], trace.lists['dispatch_kind']
    real = executor.wait_for_ready_callbacks
    clock = time.time_ns

    def wrapped(*args, **kwargs):
        r = real(*args, **kwargs)
        e = r[1]
        if e is speed_sub:
            kind = 'speed'
        elif isinstance(e, Subscription):
            kind = 'subscription'
        elif isinstance(e, Timer):
            kind = 'timer'
        elif isinstance(e, Service):
            kind = 'service'
        elif isinstance(e, GuardCondition):
            kind = 'guard'
        else:
            kind = 'waitable'
        t_list.append(clock())
        k_list.append(KIND_CODES[kind])
        return r
    executor.wait_for_ready_callbacks = wrapped


def _wrap_speed(trace, sub, callback):
    """Replace the speed subscription's callback by one taking the message info too."""
    lists = trace.lists
    rx, src, cin, cout, stamp = (lists[k].append for k in
                                 ('cb_rx', 'cb_src', 'cb_in', 'cb_out', 'cb_stamp'))
    clock = time.time_ns

    def traced(msg, info):
        cin(clock())
        rx(info.get('received_timestamp', 0))
        src(info.get('source_timestamp', 0))
        header = getattr(msg, 'header', None)      # message objects (the relay)
        st = header.stamp if header is not None else None
        # serialised bytes (the estimator): filled in by the step wrapper
        stamp(st.sec * 1_000_000_000 + st.nanosec if st is not None else -1)
        trace.n_cb += 1
        try:
            callback(msg)
        finally:
            cout(clock())
    sub.callback = traced


def wrap_outputs(node, after):
    """Call ``after(topic, duration_ns)`` after every publish of ``node``; returns an undo.

    The estimator's ``observe_publishes`` for its outputs (published through the
    publishers' handles) when it has it, and ``Publisher.publish`` of every other publisher
    (the relay, ``/diagnostics``, a node of an older tree).
    """
    undo = []
    observed = set()
    if hasattr(node, 'observe_publishes'):
        undo.append(node.observe_publishes(lambda topic, data, dur: after(topic, dur)))
        observed = {pub.topic_name for pub, _ in node._float_outs}
        if node.battery_pub is not None:
            observed.add(node.battery_pub.topic_name)
    for pub in node.publishers:
        if pub.topic_name in observed:
            continue
        real = pub.publish

        def publish(msg, real=real, topic=pub.topic_name):
            t0 = time.time_ns()
            real(msg)
            after(topic, time.time_ns() - t0)
        pub.publish = publish
        undo.append(lambda pub=pub, real=real: setattr(pub, 'publish', real))

    def undo_all():
        for fn in undo:
            fn()
    return undo_all


def _wrap_publishers(trace, node):
    """Stamp the end of every publish: time, topic index, callback index, duration."""
    lists = trace.lists
    t_list, top, cb, dur = (lists[k].append for k in ('pub_t', 'pub_topic', 'pub_cb',
                                                      'pub_dur'))
    clock = time.time_ns
    index = {}
    for pub in node.publishers:
        index[pub.topic_name] = len(trace.topics)
        trace.topics.append(pub.topic_name)

    def after(topic, duration):
        t_list(clock())
        top(index[topic])
        cb(trace.n_cb)
        dur(duration)
    wrap_outputs(node, after)


def _wrap_timers(trace, timers):
    lists = trace.lists
    tin, tout, tid = (lists[k].append for k in ('timer_in', 'timer_out', 'timer_id'))
    clock = time.time_ns
    for i, tmr in enumerate(timers):
        real = tmr.callback

        def callback(real=real, i=i):
            tin(clock())
            try:
                return real()
            finally:
                tout(clock())
                tid(i)
        tmr.callback = callback


def _wrap_step(trace, est):
    """Stamp ``OnlineEstimator.step`` and note the sample's stamp [ns] of its callback."""
    lists = trace.lists
    sin, sout, scb, stamps = (lists[k] for k in ('step_in', 'step_out', 'step_cb', 'cb_stamp'))
    clock = time.time_ns
    real = est.step

    def step(t_s, *args, **kwargs):
        sin.append(clock())
        try:
            return real(t_s, *args, **kwargs)
        finally:
            sout.append(clock())
            scb.append(trace.n_cb)
            if stamps:
                stamps[-1] = int(round(t_s * 1e9))
    est.step = step


def _watch_gc(trace):
    lists = trace.lists
    start, stop, gen, coll = (lists[k].append for k in ('gc_start', 'gc_stop', 'gc_gen',
                                                        'gc_collected'))
    clock = time.time_ns

    def cb(phase, info):
        if phase == 'start':
            start(clock())
        else:
            stop(clock())
            gen(info['generation'])
            coll(info['collected'])
    gc.callbacks.append(cb)


def install(path, executor, node, speed_sub=None, callback=None, timers=None, est=None):
    """Trace ``node`` spun by ``executor``; the npz goes to ``path`` at exit.

    ``speed_sub`` and ``callback``: the subscription whose callback is timed with its message
    info (default: the estimator's ``_speed_sub`` and ``_on_speed``); ``est``: an object
    whose ``step`` is timed (default the estimator core's ``OnlineEstimator``).
    """
    trace = Trace(path)
    _wrap_waitset(trace)
    sub = speed_sub if speed_sub is not None else node._speed_sub
    _wrap_dispatch(trace, executor, sub)
    _wrap_speed(trace, sub, callback if callback is not None else node._on_speed)
    _wrap_publishers(trace, node)
    _wrap_timers(trace, list(node.timers) if timers is None else timers)
    core = getattr(node, 'core', None)
    if est is not None or core is not None:
        _wrap_step(trace, est if est is not None else core.est)
    _watch_gc(trace)
    atexit.register(trace.save)
    return trace


# --- analysis ------------------------------------------------------------------------------

def _first_after(times, t0, t1):
    """Index into sorted ``times`` of the first in [t0, t1), else -1 (vectorised)."""
    i = np.searchsorted(times, t0)
    ok = (i < len(times)) & (np.take(times, np.minimum(i, len(times) - 1), mode='clip') < t1)
    return np.where(ok, i, -1)


def breakdown(tr, sent_wall, stamps_ns, recv=None, last=None):
    """Per-sample phases [µs] of one traced run.

    ``tr``: the loaded npz; ``sent_wall``: the driver's system-clock send stamps per sample;
    ``stamps_ns``: the samples' header stamps [ns] (to find each callback's sample);
    ``recv``/``last``: (source_ns, received_ns) per sample of the first / last output topic
    in the receiver (NaN where not matched). Returns a dict of arrays over the samples the
    node handled in a callback of their own.
    """
    cb_in, cb_out, cb_rx = tr['cb_in'], tr['cb_out'], tr['cb_rx']
    n = len(cb_in)
    index = {int(s): k for k, s in enumerate(stamps_ns)}
    # callbacks matched to their sample by its stamp (the relay's message, the step's time)
    k = np.array([index.get(int(s), -1) for s in tr['cb_stamp'][:n]], dtype=np.int64)
    ok = (k >= 0) & (k < len(sent_wall))
    cb = np.flatnonzero(ok)
    k = k[ok]
    res = {'sample': k, 'send': sent_wall[k]}
    res['input_hop'] = (cb_rx[cb] - sent_wall[k]) / 1e3
    wr = tr['wait_ret']
    # the wait return that woke the executor for this callback: the last one before entry
    j = np.searchsorted(wr, cb_in[cb]) - 1
    wake = np.where(j >= 0, wr[np.maximum(j, 0)], cb_rx[cb])
    res['wake'] = (wake - cb_rx[cb]) / 1e3               # DDS reception -> wait returned
    res['dispatch'] = (cb_in[cb] - wake) / 1e3           # wait return -> callback entry
    res['callback'] = (cb_out[cb] - cb_in[cb]) / 1e3
    if len(tr['step_in']):
        si = np.full(n + 1, -1, dtype=np.int64)
        si[tr['step_cb']] = tr['step_in']
        so = np.full(n + 1, -1, dtype=np.int64)
        so[tr['step_cb']] = tr['step_out']
        res['to_step'] = (si[cb + 1] - cb_in[cb]) / 1e3
        res['step'] = (so[cb + 1] - si[cb + 1]) / 1e3
    pub_cb, pub_t = tr['pub_cb'], tr['pub_t']
    first = np.full(n + 1, -1, dtype=np.int64)
    lastp = np.full(n + 1, -1, dtype=np.int64)
    count = np.bincount(pub_cb, minlength=n + 1)
    # pub_cb is non-decreasing: first/last publish of each callback
    if len(pub_cb):
        starts = np.searchsorted(pub_cb, np.arange(n + 1), side='left')
        ends = np.searchsorted(pub_cb, np.arange(n + 1), side='right') - 1
        has = count > 0
        first[has] = pub_t[starts[has]]
        lastp[has] = pub_t[ends[has]]
    res['publishes'] = count[cb + 1]
    res['to_first_publish'] = (first[cb + 1] - cb_in[cb]) / 1e3
    res['to_last_publish'] = (lastp[cb + 1] - cb_in[cb]) / 1e3
    res['node_first'] = (first[cb + 1] - cb_rx[cb]) / 1e3      # reception -> first publish
    res['node_last'] = (lastp[cb + 1] - cb_rx[cb]) / 1e3
    for name, r in (('first', recv), ('last', last)):
        if r is not None:
            src, rcv = r
            res[f'{name}_latency'] = (rcv[k] - sent_wall[k]) / 1e3
            res[f'{name}_out_hop'] = (rcv[k] - src[k]) / 1e3
    # what else ran in the 20 ms before the sample's last publish (timers, GC, other waits)
    end = np.where(lastp[cb + 1] > 0, lastp[cb + 1], cb_out[cb])
    for name, t0s, t1s in (('timer', tr['timer_in'], tr['timer_out']),
                           ('gc', tr['gc_start'], tr['gc_stop'])):
        busy = np.zeros(len(cb))
        for a, b in zip(t0s, t1s):
            lo, hi = np.maximum(a, cb_rx[cb]), np.minimum(b, end)
            busy += np.maximum(hi - lo, 0) / 1e3
        res[f'{name}_overlap'] = busy
    res['waits_between'] = np.diff(np.searchsorted(wr, np.concatenate(
        ([cb_in[cb][0] - 1], cb_in[cb]))))
    return res


def tail(res, key, frac=0.02, cols=None):
    """Median of every phase over all samples and over the slowest ``frac`` by ``key``."""
    x = res[key]
    good = np.isfinite(x)
    order = np.argsort(np.where(good, x, -np.inf))[::-1]
    m = max(1, int(round(frac * good.sum())))
    slow = order[:m]
    cols = cols or [c for c in res if c not in ('sample', 'send')]
    out = {}
    for c in cols:
        a = np.asarray(res[c], dtype=float)
        out[c] = (float(np.nanmedian(a[good])), float(np.nanmedian(a[slow])),
                  float(np.nanmean(a[slow])))
    return out, slow
