"""End-to-end latency of the energy_estimator node: speed message in -> power message out.

For each powertrain and input rate, the estimator runs as its own process (the console
script, default parameters, DDS on loopback) and a probe process publishes
``geometry_msgs/TwistStamped`` speed samples at a fixed rate and subscribes to
``energy/wheel_power``. Header stamps are synthetic (k / rate), so the expected output of
every sample is known in advance (:func:`energy_models.simulate` on the same samples) and each
received power is matched to the sample that caused it by its exact value: lost, duplicated
or reordered messages are counted, not guessed. Latency = probe receive time - probe send
time (both ``time.perf_counter_ns`` in the probe process, so it includes both DDS hops and the
probe's own Python overhead). CPU use is the estimator process's user+system time over the
run (/proc), in % of one core.

    python bench/bench_node_latency.py [--quick] [--duration-s 60] [--rates 100 1000]
        [--configs icev_compact bev_compact] [--reliable] [--baseline [--paired]]

With ``--paired`` every node case runs between two runs of the bare relay (relay, node,
relay, ...: one relay between two consecutive cases serves both) and is compared with those
two (:func:`paired_ratios`, :func:`paired_summary`; ``paired`` and ``paired_summary`` in the
JSON instead of ``vs_relay``).

Writes a markdown table to stdout and JSON to ``bench/results/node_latency.json``.
"""
import argparse
import json
import math
import os
from pathlib import Path
import subprocess
import sys
import threading
import time

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, os.environ.get('VE_BENCH_TREE', str(REPO)))   # --before-tree runs
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# every process of the run (driver, node or relay, receiver) with rclpy's default message
# construction: ROS_PYTHON_CHECK_FIELDS (set in the test environment) adds per-field type
# checks to every message object the node or the relay builds or takes
CHECK_FIELDS = os.environ.pop('ROS_PYTHON_CHECK_FIELDS', None)
os.environ.setdefault('ROS_DOMAIN_ID', str(90 + os.getpid() % 10))
DEFAULT_OUT = HERE / 'results' / 'node_latency.json'
CLK_TCK = os.sysconf('SC_CLK_TCK')
TRACE_ENV = 'VE_NODE_TRACE'     # node_trace.ENV: npz path, the node process traces itself


def machine():
    """CPU model, core count, Python version."""
    from machine_info import machine as info
    return info()


def cpu_seconds(pid):
    """user + system CPU time of process ``pid`` [s]."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def speed_profile(n, rate_hz):
    """Stamp and speed arrays of a never-stopping profile (unique powers for matching)."""
    k = np.arange(n)
    t = 1000.0 + k / rate_hz
    v = 15.0 + 8.0 * np.sin(2 * np.pi * t / 37.0) + 2.0 * np.sin(2 * np.pi * t / 5.3)
    return t, v


def serve_relay(topics=None, battery=None):
    """Baseline: a bare rclpy node relaying TwistStamped speed to Float64 (no physics).

    Without ``topics``: one Float64 on ``energy/wheel_power`` per sample, the first sample
    included. With ``topics`` (the like-for-like peer, config ``relay:NAME``): the same
    messages the node NAME publishes per sample, in its order (:func:`output_topics`): a
    Float64 holding the speed on each of ``topics`` and, with ``battery`` (its topic name),
    a ``sensor_msgs/BatteryState`` with the sample's header stamp; from the second sample
    on (the node needs two for an interval). Every message's CDR bytes are made first, the way the
    node makes its own (a Float64: the encapsulation header and the value packed with
    ``struct``; battery/state: a serialised template with the sample's stamp patched in,
    the rest constant; both checked against ``serialize_message`` at start-up), then they
    are published back to back (``Publisher.publish`` of bytes): between two writes nothing
    but the rclpy call, so the writes' spacing is the middleware's own.
    """
    import struct
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.serialization import deserialize_message, serialize_message
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import BatteryState
    from std_msgs.msg import Float64
    from nodes.ros.msgs import output_qos, sensor_qos
    rclpy.init()
    node = rclpy.create_node('bench_relay')
    if not topics:
        pub = node.create_publisher(Float64, 'energy/wheel_power', 10)

        def relay(m):
            pub.publish(Float64(data=m.twist.linear.x))
    else:
        pubs = [node.create_publisher(Float64, t, output_qos()) for t in topics]
        bpub = (node.create_publisher(BatteryState, battery, output_qos())
                if battery else None)
        head = serialize_message(Float64(data=1.5))[:4]
        pack = struct.Struct('<d').pack
        assert head + pack(1.5) == serialize_message(Float64(data=1.5))
        b = BatteryState()
        b.voltage, b.percentage, b.present = 400.0, 0.5, True
        b.power_supply_status = BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        template = serialize_message(b)
        stamp = struct.Struct('<iI')
        probe = bytearray(template)
        stamp.pack_into(probe, 4, 1234, 5678)
        back = deserialize_message(bytes(probe), BatteryState)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1234, 5678)
        seen = [False]

        def relay(m):
            if not seen[0]:
                seen[0] = True
                return
            x = pack(m.twist.linear.x)
            out = [head + x for _ in pubs]
            if bpub is not None:
                st = m.header.stamp
                bb = bytearray(template)
                stamp.pack_into(bb, 4, st.sec, st.nanosec)
                bb = bytes(bb)
            for p, o in zip(pubs, out):
                p.publish(o)
            if bpub is not None:
                bpub.publish(bb)
    sub = node.create_subscription(TwistStamped, 'vehicle/speed', relay, sensor_qos())
    print('publishing', flush=True)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    if os.environ.get(TRACE_ENV):
        import node_trace
        node_trace.install(os.environ[TRACE_ENV], ex, node, speed_sub=sub, callback=relay)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()
    return 0


RELAY = 'relay'     # the bare relay of one Float64
RELAY_OF = 'relay:'  # config prefix: the bare relay of the node NAME's outputs (relay:NAME)


def is_relay(config):
    """True for the bare relay and the relay of a node's outputs (no physics in either)."""
    return config == RELAY or config.startswith(RELAY_OF)


def output_topics(config):
    """(Float64 topics in publishing order, whether battery/state follows) of node ``config``."""
    from nodes.estimator.core import EstimatorCore, split_parameters
    from nodes.estimator_node import config_params
    if config.startswith(STUB):
        config = config[len(STUB):]
    vehicle, node, _ = split_parameters(config_params(config))
    core = EstimatorCore(vehicle, node)
    return list(core.float_topics), bool(core.has_battery)


STUB = 'stub:'      # config prefix: the node with its powertrain chain stubbed out
BEFORE = 'before:'  # config prefix: the node of another source tree (--before-tree)


def stub_powertrain(pt):
    """Replace ``pt.run`` by a near-zero-cost stand-in (benchmark only, not product code).

    The stand-in returns the output keys of the real chain (one trial interval, so the node
    publishes the same topics; floats for the online step's one-interval floats, arrays for
    batches) with ``wheel_power_w`` = the interval's end stamp, so the
    probe can match every output to its sample, and leaves the state unchanged. What is
    left of the node's latency is then everything around the model: executor, callback,
    input cache, messages, publishing, diagnostics.
    """
    from energy_models.profile import single_interval
    out, _ = pt.run(single_interval(0.0, 0.0, 0.0, 1.0, 0.0, 0.0), pt.initial_state())
    template = {k: np.asarray(a) for k, a in out.items()}

    scalar = {k: float(a.reshape(-1)[0]) if a.dtype.kind == 'f' else a.reshape(-1)[0].item()
              for k, a in template.items()}

    def run(iv, state):
        if np.ndim(iv.t_s) == 0:        # the online step: one interval as Python floats
            res = dict(scalar)
            res['dt_s'] = iv.dt_s
            res['wheel_power_w'] = float(iv.t_s)
            return res, state
        n = len(iv.t_s)
        res = {k: (a if n == 1 else np.broadcast_to(a, (n,)).copy())
               for k, a in template.items()}
        res['wheel_power_w'] = np.asarray(iv.t_s, dtype=float)
        return res, state
    pt.run = run
    pt._online_key = lambda: None   # no compiled online step on vectors: the stand-in runs
    return pt


def serve_traced(argv):
    """The estimator console script, traced (:mod:`node_trace`) when VE_NODE_TRACE is set."""
    import nodes.estimator_node as en
    path = os.environ.get(TRACE_ENV)
    real_spin = en.spin

    def spin(executor, context=None, until=None):
        if path:
            import node_trace
            node_trace.install(path, executor, executor.get_nodes()[0])
        return real_spin(executor, context, until)
    en.spin = spin
    if argv[:1] == ['--stub']:
        return serve_stub(argv[1:])
    return en.main(['energy_estimator'] + list(argv))


def serve_stub(argv):
    """The estimator console script with :func:`stub_powertrain` applied to its powertrain."""
    import nodes.estimator.core as core
    from nodes.estimator_node import main as estimator_main
    real = core.build_powertrain
    core.build_powertrain = lambda cfg: stub_powertrain(real(cfg))
    return estimator_main(['energy_estimator'] + list(argv))


def node_stamps(t):
    """Stamps as the node sees them: through builtin_interfaces/Time (ns)."""
    from nodes.ros.msgs import s_to_stamp, stamp_to_s
    return np.array([stamp_to_s(s_to_stamp(x)) for x in t])


def expected_index(config, t, v):
    """Map expected wheel power -> interval index (the output of sample k+1 is index k)."""
    if is_relay(config):
        return {float(x): i for i, x in enumerate(v[1:])}, len(v) - 1
    # the node integrates at the header stamps: t through builtin_interfaces/Time (ns), which
    # is not always the same double (64 samples of 20001 at 1 kHz), and then neither is the
    # power: matching on t itself would count those intervals as lost
    t = node_stamps(t)
    if config.startswith(STUB):
        return {float(x): i for i, x in enumerate(t[1:])}, len(t) - 1
    from energy_models import build_powertrain, simulate
    from nodes.common.config import load_config
    out = simulate(build_powertrain(load_config(config)), t, v).outputs['wheel_power_w']
    return {float(p): i for i, p in enumerate(out)}, len(out)


def _split(config):
    """(tree label or '', config without it): ``before:NAME`` runs from ``--before-tree``."""
    if config.startswith(BEFORE):
        return BEFORE, config[len(BEFORE):]
    return '', config


def start_estimator(config, reliable, tag, params=(), executor='single', before_tree=None,
                    trace=None, prefix=''):
    """The estimator console script as a subprocess; returns the Popen after start-up.

    ``trace``: npz path; the process then traces itself (:mod:`node_trace`). ``prefix``
    (``relay:NAME`` only): put before every output topic name (the simultaneous peer).
    """
    label, config = _split(config)
    tree = Path(before_tree) if label else REPO
    env = dict(os.environ)
    if label:
        env['PYTHONPATH'] = env['VE_BENCH_TREE'] = str(tree)
    me = [sys.executable, str(Path(__file__).resolve())]
    if trace:
        env[TRACE_ENV] = str(trace)
    if config.startswith(STUB):
        head = me + (['--serve-traced', '--stub'] if trace else ['--serve-stub']) + [
            '--config', config[len(STUB):]]
    elif trace:
        head = me + ['--serve-traced', '--config', config]
    else:
        head = [sys.executable, '-m', 'nodes.estimator_node', '--config', config]
    cmd = head + ['--executor', executor, '--ros-args',
                  '-r', f'__node:=bench_{tag.replace(":", "_")}', '-p', 'node.speed_type:=twist']
    for p in params:
        cmd += ['-p', p]
    if reliable:
        cmd += ['-p', 'node.qos.input_reliability:=reliable']
    if config == RELAY:
        cmd = [sys.executable, str(Path(__file__).resolve()), '--serve-relay']
    elif config.startswith(RELAY_OF):
        topics, battery = output_topics(config[len(RELAY_OF):])
        cmd = [sys.executable, str(Path(__file__).resolve()), '--serve-relay', '--topics',
               *[prefix + x for x in topics]] + (
                   ['--battery-topic', prefix + 'battery/state'] if battery else [])
    proc = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 60
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if 'publishing' in line:
            threading.Thread(target=proc.stdout.read, daemon=True).start()   # drain
            return proc
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise RuntimeError(f'estimator did not start: {cmd}:\n{"".join(lines[-5:])}')


def serve_receiver(n, out_path, last_topic=None, last_n=0, poll_s=0.0, peer=''):
    """The measuring end: bare subscriptions on the node's outputs in a process of its own.

    No executor: one rclpy wait set holding only ``energy/wheel_power`` (the first topic the
    node publishes per sample) and, with ``last_topic``, the last one it publishes per sample
    (``battery/state`` or a Float64 topic); no parameter services, timers or guard
    conditions, GC off, messages taken raw (CDR bytes, values unpacked with ``struct``).
    For every message it keeps the value (for battery/state: its header stamp [ns]),
    ``time.monotonic_ns()`` right after the take, and the middleware's
    ``received_timestamp`` / ``source_timestamp`` (system clock, ns: when DDS received the
    output here / when the node published it). Stops after ``n`` power and ``last_n`` last
    messages, or on a ``stop`` line on stdin (the driver is done and has waited for the
    drain); writes ``out_path`` (npz) and exits. ``poll_s`` > 0: no wait set; the process
    sleeps ``poll_s`` between sweeps of takes, so nothing in it but the middleware's own
    threads wakes per message (the middleware stamps do not change meaning; the
    monotonic take times then measure the polling, not the latency). ``peer``: a topic
    prefix; the same first (and last) topic under it too (``peer_value``, ...,
    ``peer_last_value``, ...; ``last_n`` of each), in the same wait set: the simultaneous
    peer of :func:`run_case`.
    """
    import gc
    import select
    import struct
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import BatteryState
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('bench_receiver', start_parameter_services=False)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    float_value = struct.Struct('<4xd').unpack_from     # CDR header + float64
    stamp = struct.Struct('<4xiI').unpack_from          # CDR header + stamp sec, nanosec

    def stamp_ns(data):
        sec, nsec = stamp(data)
        return (sec * 1_000_000_000 + nsec,)
    chans = [('', Float64, 'energy/wheel_power', n, float_value)]
    if last_topic:
        battery = last_topic == 'battery/state'
        chans.append(('last_', BatteryState if battery else Float64, last_topic, last_n,
                      stamp_ns if battery else float_value))
    if peer:
        chans += [('peer_' + c[0], c[1], peer + c[2], last_n, c[4]) for c in chans]
    subs, rec = [], {}
    for prefix, msg_type, topic, count, value_of in chans:
        sub = node.create_subscription(msg_type, topic, lambda m: None, qos, raw=True)
        subs.append((prefix, sub, msg_type, count, value_of))
        rec[prefix] = [np.full(count, np.nan)] + [np.zeros(count, dtype=np.int64)
                                                  for _ in range(3)] + [0]
    ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
    deadline = time.monotonic() + 60
    while any(s.get_publisher_count() == 0 for _, s, *_ in subs) and \
            time.monotonic() < deadline:
        time.sleep(0.02)
    print('ready', flush=True)
    gc.collect()
    gc.disable()
    clock = time.monotonic_ns

    def done():
        return all(rec[p][4] >= c for p, _, _, c, _ in subs)

    while not done():
        if poll_s > 0:
            time.sleep(poll_s)
        else:
            ws.clear_entities()
            for _, sub, *_ in subs:
                ws.add_subscription(sub.handle)
            ws.wait(100_000_000)
        taken = False
        for prefix, sub, msg_type, count, value_of in subs:
            r_ = rec[prefix]
            handle = sub.handle
            while r_[4] < count:
                with handle:
                    r = handle.take_message(msg_type, True)
                if r is None:
                    break
                i = r_[4]
                r_[2][i] = clock()
                data, info = r
                r_[0][i] = value_of(data)[0]
                r_[1][i] = info['received_timestamp']
                r_[3][i] = info['source_timestamp']
                r_[4] = i + 1
                taken = True
        if not taken and select.select([sys.stdin], [], [], 0)[0]:
            break                               # 'stop' (or the driver is gone)
    out = {}
    for prefix, r_ in rec.items():
        i = r_[4]
        out.update({prefix + 'value': r_[0][:i], prefix + 'received_ns': r_[1][:i],
                    prefix + 'mono_ns': r_[2][:i], prefix + 'source_ns': r_[3][:i]})
    np.savez(out_path, **out)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def last_topic_of(config):
    """The topic the node publishes last per sample (``battery/state`` or a Float64), or None.

    ``relay:NAME`` publishes what NAME does; the bare relay only one topic (None).
    """
    if config == RELAY:
        return None
    if config.startswith(RELAY_OF):
        config = config[len(RELAY_OF):]
    topics, battery = output_topics(config)
    return 'battery/state' if battery else topics[-1]


def start_receiver(n, out_path, last_topic=None, last_n=0, poll_s=0.0, peer=''):
    """:func:`serve_receiver` as a subprocess; returns the Popen once it is matched."""
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), '--serve-receiver',
                             str(n), str(out_path), last_topic or '', str(last_n),
                             str(poll_s), peer],
                            stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    if proc.stdout.readline().strip() != 'ready':
        proc.kill()
        raise RuntimeError('receiver did not start')
    return proc


def match_times(pub, timeout_s=30.0, want=1):
    """Wait until ``pub`` has ``want`` subscribers; seconds until it had 1, ..., ``want``.

    NaN for a count not reached within ``timeout_s`` (the caller reads the count itself).
    """
    t0 = time.monotonic()
    got = [math.nan] * want
    while time.monotonic() - t0 < timeout_s:
        c = pub.get_subscription_count()
        for k in range(min(c, want)):
            if math.isnan(got[k]):
                got[k] = time.monotonic() - t0
        if c >= want:
            break
        time.sleep(0.005)
    return got


def drive(pub, msgs, rate_hz):
    """Publish ``msgs`` at ``rate_hz`` from a thread of its own; send stamps (ns).

    The thread does nothing else (no executor in this process: a publisher needs none), GC
    is frozen and off while it runs, each sample is stamped right before ``publish`` on the
    monotonic and the system clock (the latter compares with the middleware's stamps in the
    receiver). Sleeps, never busy-waits (2 cores: a spinning driver would take one from the
    node). The monotonic clock is read again after each ``publish`` and the lateness of each
    send against its slot kept (``drive.publish_ns``, ``drive.late_ns``): a stall of the driver
    itself (its publish call, or the process not scheduled) shows there, not as the node's.
    Returns (monotonic ns, system ns, send span [s]).
    """
    import gc
    n = len(msgs)
    mono, wall = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    after = np.zeros(n, dtype=np.int64)
    targets = np.zeros(n, dtype=np.int64)
    span = [math.nan]
    period_ns = int(1e9 / rate_hz)

    def loop():
        clock, system, publish = time.monotonic_ns, time.time_ns, pub.publish
        t0 = clock()
        for k in range(n):
            target = t0 + k * period_ns
            now = clock()
            if target > now:
                time.sleep((target - now) / 1e9)
            targets[k] = target
            mono[k] = clock()
            wall[k] = system()
            publish(msgs[k])
            after[k] = clock()
        span[0] = (clock() - t0) / 1e9

    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        th = threading.Thread(target=loop, name='bench-driver')
        th.start()
        th.join()
    finally:
        gc.enable()
        gc.unfreeze()
    drive.publish_ns, drive.late_ns = after - mono, mono - targets
    return mono, wall, span[0]


def driver_stats(publish_ns, late_ns, stall_ns=5_000_000):
    """The driver's own timing: its publish calls and its lateness against the slots [µs]."""
    pub, late = publish_ns / 1e3, late_ns / 1e3
    k = int(np.argmax(pub)) if len(pub) else -1
    return {'driver_publish_median_us': float(np.median(pub)) if len(pub) else math.nan,
            'driver_publish_max_us': float(pub.max()) if len(pub) else math.nan,
            'driver_publish_max_sample': k,
            'driver_late_max_us': float(late.max()) if len(late) else math.nan,
            'driver_stalls': int((publish_ns > stall_ns).sum() + (late_ns > stall_ns).sum())}


SIM = 'sim:'         # config prefix: node NAME and relay:NAME on the same samples at once
PEER = 'peer/'       # the simultaneous relay's topic prefix


def run_case(config, rate_hz, duration_s, reliable, params=(), executor='single',
             before_tree=None, trace=None, receiver_poll_s=0.0, peer_first=False):
    """One powertrain at one rate: latency stats, loss, CPU.

    Three processes: this driver (publisher only), the node under test, the receiver
    (:func:`serve_receiver`). Latency ("wire") = the receiver's middleware reception stamp
    of the output - the driver's system-clock stamp before publishing the input: both DDS
    hops and the node, none of the receiver's own wake-up; "e2e" adds the receiver's
    wake-up and take (monotonic clock in both processes); "to publish" = the node's
    middleware publish stamp of the output - the send stamp (the input hop and the node).
    ``receiver_poll_s``: :func:`serve_receiver`'s polling mode (0: its wait set).

    ``sim:NAME``: the node NAME and its relay ``relay:NAME`` (outputs under ``peer/``) both
    subscribed to the driver at the same time (``sim:relay:NAME``: two such relays, the
    resolution of that comparison), the receiver taking both; the row is the
    node's, plus ``simultaneous`` (:func:`simultaneous_stats`: both on the same samples).
    ``peer_first``: start the relay before the node (the order may decide which of the two
    the driver's middleware writes to first).
    """
    import tempfile
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import TwistStamped
    from nodes.ros.msgs import s_to_stamp

    n = int(duration_s * rate_hz) + 1
    t, v = speed_profile(n, rate_hz)
    sim = config.startswith(SIM)
    if sim:
        config = config[len(SIM):]
    index, n_out = expected_index(_split(config)[1], t, v)
    base = config[len(RELAY_OF):] if config.startswith(RELAY_OF) else _split(config)[1]
    peer = None
    if sim and peer_first:
        peer = start_estimator(RELAY_OF + base, False, 'peer', prefix=PEER)
    proc = start_estimator(config, reliable, f'{config}_{int(rate_hz)}', params, executor,
                           before_tree, trace)
    if sim and not peer_first:
        peer = start_estimator(RELAY_OF + base, False, 'peer', prefix=PEER)
    tmp = tempfile.TemporaryDirectory(prefix='bench_node_latency_')
    out_path = Path(tmp.name) / 'received.npz'
    rec = None
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('bench_driver', context=ctx, start_parameter_services=False)
    try:
        # the relay also answers the first sample (the estimator needs two for an interval)
        last_topic = last_topic_of(_split(config)[1])
        rec = start_receiver(n if config == RELAY else n_out, out_path, last_topic, n_out,
                             receiver_poll_s, PEER if sim else '')
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        pub = node.create_publisher(TwistStamped, 'vehicle/speed', qos)
        # every subscriber of the run matched: the node and, with sim:, its relay (waiting
        # for the first one only let a run start before the other had discovered the
        # driver: its first samples then never reached it, counted as lost)
        subscribers = 2 if sim else 1
        match_times(pub, 30.0, subscribers)
        matched = pub.get_subscription_count()
        time.sleep(1.5)           # the rest of discovery (the node's other endpoints)
        msgs = []
        for k in range(n):
            m = TwistStamped()
            m.header.stamp = s_to_stamp(t[k])
            m.twist.linear.x = float(v[k])
            msgs.append(m)
        load0 = os.getloadavg()[0]
        cpu0, wall0 = cpu_seconds(proc.pid), time.monotonic()
        sent, sent_wall, send_span = drive(pub, msgs, rate_hz)
        driver = driver_stats(drive.publish_ns, drive.late_ns)
        try:
            rec.wait(timeout=3.0)              # drain: it stops by itself when all arrived
        except subprocess.TimeoutExpired:
            rec.stdin.write('stop\n')
            rec.stdin.flush()
            rec.wait(timeout=10)
        cpu1, wall1 = cpu_seconds(proc.pid), time.monotonic()
        load1 = os.getloadavg()[0]
        got = np.load(out_path)
        value, mono, rcv, src = (got[k] for k in ('value', 'mono_ns', 'received_ns',
                                                  'source_ns'))
        last = {k[5:]: got[k] for k in got.files if k.startswith('last_')}
        peer_got = {k[5:]: got[k] for k in got.files if k.startswith('peer_')}
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        tmp.cleanup()
        for pr in (proc, peer):
            if pr is None:
                continue
            pr.send_signal(2)
            try:
                pr.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pr.kill()
    k = np.array([index.get(float(x), -1) for x in value], dtype=np.int64)
    seen = np.zeros(n_out, dtype=bool)
    first = np.zeros(len(k), dtype=bool)
    for j, i in enumerate(k):
        if i >= 0 and not seen[i]:
            seen[i] = first[j] = True
    unmatched = int((k < 0).sum())
    duplicates = int(len(k) - unmatched - first.sum())
    i = k[first] + 1                                 # output of interval i-1 <- sample i
    wire_us = (rcv[first] - sent_wall[i]) / 1e3
    e2e_us = (mono[first] - sent[i]) / 1e3
    pub_us = (src[first] - sent_wall[i]) / 1e3
    wall = wall1 - wall0
    ok = len(wire_us) > 0
    last_us = last_latency(last_topic, last, t, sent_wall, n_out)
    lk, lj = last_samples(last_topic, last, t, n_out)
    split = None
    if len(lk):
        split = last_split(sent_wall, per_sample(n, i, np.flatnonzero(first),
                                                 {'source_ns': src, 'received_ns': rcv}),
                           per_sample(n, lk, lj, last))
    traced = None
    if trace:
        traced = trace_summary(trace, t, sent_wall, i, np.flatnonzero(first),
                               {'source_ns': src, 'received_ns': rcv}, lk, lj, last)

    def stat(a, f):
        return float(f(a)) if ok else math.nan

    row = {
        'config': config, 'rate_hz': rate_hz, 'duration_s': duration_s, 'executor': executor,
        'input_reliability': ('reliable' if reliable else 'best_effort (default)') +
        ''.join(f', {p}' for p in params),
        'sent': n, 'expected_outputs': n_out, 'received': int(seen.sum()),
        'lost': int(n_out - seen.sum()), 'loss_pct': 100.0 * (n_out - seen.sum()) / n_out,
        'unmatched': unmatched, 'duplicates': duplicates,
        'lost_where': lost_where(seen), 'subscribers_matched': [matched, subscribers],
        'achieved_rate_hz': (n - 1) / send_span if send_span > 0 else math.nan,
        'latency_median_us': stat(wire_us, np.median),
        'latency_p99_us': stat(wire_us, lambda a: np.percentile(a, 99)),
        'latency_max_us': stat(wire_us, np.max),
        'e2e_median_us': stat(e2e_us, np.median),
        'e2e_p99_us': stat(e2e_us, lambda a: np.percentile(a, 99)),
        'to_publish_median_us': stat(pub_us, np.median),
        'to_publish_p99_us': stat(pub_us, lambda a: np.percentile(a, 99)),
        'last_topic': last_topic, 'last_received': len(last_us),
        'last_latency_median_us': float(np.median(last_us)) if len(last_us) else math.nan,
        'last_latency_p99_us': (float(np.percentile(last_us, 99)) if len(last_us)
                                else math.nan),
        'receiver_poll_s': receiver_poll_s,
        'estimator_cpu_pct': 100.0 * (cpu1 - cpu0) / wall if wall > 0 else math.nan,
        'load_average_1min': [load0, load1],         # machine load at start and end of case
        **driver,
    }
    if split is not None:
        row['last_split'] = split
    if sim:
        row['config'] = SIM + config
        node_first = per_sample(n, i, np.flatnonzero(first),
                                {'source_ns': src, 'received_ns': rcv})[1]
        node_last = per_sample(n, lk, lj, last)[1] if len(lk) else np.full(n, np.nan)
        pindex, _ = expected_index(RELAY_OF, t, v)
        pk = np.array([pindex.get(float(x), -1) for x in peer_got['value']], dtype=np.int64)
        pj = np.flatnonzero(pk >= 0)
        peer_first_rcv = per_sample(n, pk[pj] + 1, pj, peer_got)[1]
        plast = {x[5:]: peer_got[x] for x in peer_got if x.startswith('last_')}
        pk2, pj2 = last_samples(last_topic, plast, t, n_out)
        peer_last_rcv = (per_sample(n, pk2, pj2, plast)[1] if len(pk2)
                         else np.full(n, np.nan))
        row['simultaneous'] = simultaneous_stats(
            sent_wall, node_first, node_last, peer_first_rcv, peer_last_rcv)
        row['simultaneous'].update(peer=RELAY_OF + base, peer_started_first=peer_first,
                                   peer_lost=int(n_out - len(pj)))
        peer_seen = np.zeros(n_out, dtype=bool)
        peer_seen[pk[pj][pk[pj] < n_out]] = True
        row['simultaneous']['peer_lost_where'] = lost_where(peer_seen)
    if traced is not None:
        row['trace'] = traced
    return row


def lost_where(seen):
    """Where the lost outputs of a case lie (``seen``: per expected output, received or not).

    ``leading``: before the first one received (the node had not yet discovered the driver,
    a start-up matter); ``trailing``: after the last one; ``inside``: between them (the run
    itself lost them); ``runs``: the number of unbroken stretches of lost outputs inside.
    """
    seen = np.asarray(seen, dtype=bool)
    got = np.flatnonzero(seen)
    if not len(got):
        return {'leading': int(len(seen)), 'trailing': 0, 'inside': 0, 'runs': 0}
    mid = ~seen[got[0]:got[-1] + 1]
    starts = np.flatnonzero(mid & ~np.concatenate(([False], mid[:-1])))
    return {'leading': int(got[0]), 'trailing': int(len(seen) - 1 - got[-1]),
            'inside': int(mid.sum()), 'runs': int(len(starts))}


def simultaneous_stats(sent_wall, node_first, node_last, peer_first, peer_last,
                       within_us=None):
    """The node and its relay measured on the same samples: p99 of each, and their difference.

    Arguments: per sample the receiver's middleware stamp [ns] of the node's first and last
    output and of the relay's (NaN where none matched); ``sent_wall``: the driver's send
    stamps [ns]. Only samples where all present ones matched count (the last topics only
    when both have one). Returns ``samples``, the median and p99 wire latency [µs] of each
    (``node_first``, ``node_last``, ``peer_first``, ``peer_last``), the p99 differences node
    - relay (first - first, last - last, and the node's last - the relay's first, the
    1-topic comparison), and ``within`` (first and last differences <= ``within_us``,
    default the issue's 0.5 ms).
    """
    within_us = WITHIN_US if within_us is None else within_us
    sent = np.asarray(sent_wall, dtype=float)[:len(node_first)]
    cols = {'node_first': node_first, 'node_last': node_last, 'peer_first': peer_first,
            'peer_last': peer_last}
    has_last = bool(np.isfinite(node_last).any() and np.isfinite(peer_last).any())
    if not has_last:
        cols = {k: a for k, a in cols.items() if 'last' not in k}
    ok = np.logical_and.reduce([np.isfinite(a) for a in cols.values()])
    m = int(ok.sum())
    out = {'samples': m}
    if not m:
        return out
    p99 = {}
    for k, a in cols.items():
        lat = (a[ok] - sent[ok]) / 1e3
        p99[k] = float(np.percentile(lat, 99))
        out[k] = {'median_us': float(np.median(lat)), 'p99_us': p99[k]}
    out['first_minus_peer_first_us'] = p99['node_first'] - p99['peer_first']
    if has_last:
        out['last_minus_peer_last_us'] = p99['node_last'] - p99['peer_last']
        out['last_minus_peer_first_us'] = p99['node_last'] - p99['peer_first']
    out['within'] = bool(out['first_minus_peer_first_us'] <= within_us and (
        not has_last or out['last_minus_peer_last_us'] <= within_us))
    return out


def simultaneous_table(rows):
    """Markdown table of the rows' :func:`simultaneous_stats`."""
    lines = ['| case | round | relay started first | samples | p99 node first / last [µs] '
             '| relay first / last [µs] | node − relay: first, last [µs] '
             '| node last − relay first [µs] | within 0.5 ms |',
             '|---|---|---|---|---|---|---|---|---|']
    nan = {'p99_us': math.nan}
    for r in rows:
        sm = r.get('simultaneous')
        if not sm or not sm['samples']:
            continue
        lines.append(
            f'| {r["config"]} | {r.get("round", 0)} | '
            f'{"yes" if sm.get("peer_started_first") else "no"} | {sm["samples"]} '
            f'| {sm["node_first"]["p99_us"]:.0f} / {sm.get("node_last", nan)["p99_us"]:.0f} '
            f'| {sm["peer_first"]["p99_us"]:.0f} / {sm.get("peer_last", nan)["p99_us"]:.0f} '
            f'| {sm["first_minus_peer_first_us"]:+.0f}, '
            f'{sm.get("last_minus_peer_last_us", math.nan):+.0f} '
            f'| {sm.get("last_minus_peer_first_us", math.nan):+.0f} '
            f'| {"yes" if sm["within"] else "no"} |')
    return '\n'.join(lines)


SPLIT_PARTS = ('to_first_publish', 'publish_gap', 'first_hop', 'last_hop', 'receive_gap',
               'last_latency')


def last_split(sent_wall, first, last, frac=0.01):
    """Where the last topic's latency goes, per sample, from the middleware's own stamps.

    ``first``, ``last``: (source_ns, received_ns) per sample of the first and the last output
    topic (:func:`per_sample`, NaN where none matched); ``sent_wall``: the driver's send
    stamps [ns]. Per sample with both topics [µs]: ``to_first_publish`` (first source -
    send: input hop and the node up to its first write), ``publish_gap`` (last source - first
    source: the node's writes in between, as the publisher's middleware stamps them),
    ``first_hop`` / ``last_hop`` (received - source of each: the output hop into the
    receiver's middleware), ``receive_gap`` (last received - first received) and
    ``last_latency`` (last received - send = to_first_publish + publish_gap + last_hop).
    Returns per part the median and p99 over those samples and the mean over the slowest
    ``frac`` of them by ``last_latency`` (what the tail is made of), and ``samples``.
    """
    fs, fr = first
    ls, lr = last
    sent = np.asarray(sent_wall, dtype=float)[:len(fs)]
    ok = np.isfinite(fs) & np.isfinite(fr) & np.isfinite(ls) & np.isfinite(lr)
    parts = {'to_first_publish': fs - sent, 'publish_gap': ls - fs, 'first_hop': fr - fs,
             'last_hop': lr - ls, 'receive_gap': lr - fr, 'last_latency': lr - sent}
    parts = {k: a[ok] / 1e3 for k, a in parts.items()}
    m = int(ok.sum())
    out = {'samples': m, 'slow_frac': frac}
    if not m:
        return out
    slow = np.argsort(parts['last_latency'], kind='stable')[-max(1, int(round(frac * m))):]
    for k in SPLIT_PARTS:
        a = parts[k]
        out[k] = {'median_us': float(np.median(a)), 'p99_us': float(np.percentile(a, 99)),
                  'slow_mean_us': float(a[slow].mean())}
    return out


def split_table(rows):
    """Markdown table of the rows' :func:`last_split` (median / p99 / slowest 1 % mean)."""
    lines = ['| case | round | samples | ' + ' | '.join(
        f'{k.replace("_", " ")} [µs]' for k in SPLIT_PARTS) + ' |',
        '|---|---|---|' + '---|' * len(SPLIT_PARTS)]
    for r in rows:
        sp = r.get('last_split')
        if not sp or not sp['samples']:
            continue
        cells = ' | '.join('{:.0f} / {:.0f} / {:.0f}'.format(
            sp[k]['median_us'], sp[k]['p99_us'], sp[k]['slow_mean_us']) for k in SPLIT_PARTS)
        lines.append(f'| {r["config"]} | {r.get("round", 0)} | {sp["samples"]} | {cells} |')
    return '\n'.join(lines)


def stamps_ns(t):
    """Header stamps [ns] of the samples at times ``t`` [s] (as the driver sends them)."""
    from nodes.ros.msgs import s_to_stamp
    return np.array([st.sec * 1_000_000_000 + st.nanosec for st in map(s_to_stamp, t)],
                    dtype=np.int64)


def last_samples(topic, got, t, n_out):
    """(sample index, message index) of the last topic's messages matched to their sample.

    ``battery/state`` is matched to its sample by its header stamp (the sample's; the first
    message of a stamp, re-publications while idle left out), a Float64
    by arrival order, only when all ``n_out`` arrived (one reliable publisher keeps order);
    otherwise (or without a last topic) empty arrays.
    """
    none = np.zeros(0, dtype=np.int64)
    if not topic or not len(got.get('value', ())):
        return none, none
    if topic == 'battery/state':
        index = {int(x): k for k, x in enumerate(stamps_ns(t))}
        k = np.array([index.get(int(x), -1) for x in got['value']], dtype=np.int64)
        # the first message of each stamp: the node re-publishes battery/state with the
        # last interval's stamp once per diagnostics period while no sample arrives (an
        # input outage), which is not that sample's output (taken as it, the outage
        # looked like a 0.3-1.4 s gap between the sample's first and last publish)
        first = np.zeros(len(k), dtype=bool)
        first[np.unique(k, return_index=True)[1]] = True
        keep = np.flatnonzero((k > 0) & first)
        return k[keep], keep
    if len(got['value']) != n_out:
        return none, none
    return np.arange(1, n_out + 1), np.arange(n_out)


def last_latency(topic, got, t, sent_wall, n_out):
    """Latency [µs] of the last output published per sample (wire: DDS receive - send)."""
    k, j = last_samples(topic, got, t, n_out)
    if not len(k):
        return np.zeros(0)
    return (got['received_ns'][j] - sent_wall[k]) / 1e3


def per_sample(n, k, j, got):
    """(source_ns, received_ns) per sample (NaN where none matched) of messages ``j``."""
    src, rcv = np.full(n, np.nan), np.full(n, np.nan)
    src[k], rcv[k] = got['source_ns'][j], got['received_ns'][j]
    return src, rcv


def trace_summary(trace_path, t, sent_wall, first_k, first_j, rec, last_k, last_j, last):
    """Per-sample phases of a traced case (:func:`node_trace.breakdown`), summarised.

    Writes them next to the trace (``*.phases.npz``); returns per phase the median over all
    samples and the median / mean over the slowest 2 % by the latency of the last topic
    (the first topic without one), plus the samples' counts of publishes.
    """
    import node_trace
    tr = np.load(trace_path)
    n = len(t)
    recv = per_sample(n, first_k, first_j, rec)
    lastr = per_sample(n, last_k, last_j, last) if len(last_k) else None
    res = node_trace.breakdown(tr, sent_wall, stamps_ns(t), recv, lastr)
    np.savez(str(trace_path).replace('.npz', '.phases.npz'), **res)
    key = 'last_latency' if lastr is not None else 'first_latency'
    summary, slow = node_trace.tail(res, key)
    gcs = tr['gc_gen']
    return {'by': key, 'phases_median_all_slow2pct_meanslow_us': summary,
            'slow_samples': res['sample'][slow].tolist(),
            'gc_collections': {int(g): int((gcs == g).sum()) for g in np.unique(gcs)},
            'gc_ms_total': float((tr['gc_stop'] - tr['gc_start']).sum() / 1e6)
            if len(gcs) else 0.0,
            'timer_calls': int(len(tr['timer_in'])),
            'waits': int(len(tr['wait_ret'])), 'callbacks': int(len(tr['cb_in']))}


def paced_cost(node, given, period_s):
    """The speed callback called once per ``period_s`` (sleeping between), as at 100 Hz.

    Back-to-back calls find the interpreter, the model and the middleware in the CPU caches;
    one sample every 10 ms does not (other processes run in between), and costs 2-4x more
    CPU per sample. Per call: thread CPU time [µs] and the wall time from entering the
    callback to its first and to its last publish (every publisher of the node wrapped).
    Returns medians and p99 (``paced_*``); the stamps restart far ahead, a new segment.
    """
    clock = time.perf_counter_ns
    import node_trace
    marks = []
    undo = node_trace.wrap_outputs(node, lambda topic, duration: marks.append(clock()))
    cpu, first, last = [], [], []
    try:
        for m in given:
            time.sleep(period_s)
            marks.clear()
            c0, t0 = time.thread_time_ns(), clock()
            node._on_speed(m)
            cpu.append((time.thread_time_ns() - c0) / 1e3)
            if marks:
                first.append((marks[0] - t0) / 1e3)
                last.append((marks[-1] - t0) / 1e3)
    finally:
        undo()
    skip = len(given) // 10
    out = {'paced_period_s': period_s, 'paced_samples': len(given) - skip}
    for name, a in (('cpu', cpu), ('to_first_publish', first), ('to_last_publish', last)):
        a = np.asarray(a[skip:])
        out[f'paced_{name}_median_us'] = float(np.median(a)) if len(a) else math.nan
        out[f'paced_{name}_p99_us'] = float(np.percentile(a, 99)) if len(a) else math.nan
    return out


def callback_cost(config, n=2000, paced_n=0, paced_s=0.01):
    """Median/p99 cost [µs] of the node's speed callback in-process (no DDS, no executor).

    Step + publishing of every output, i.e. what the estimator itself adds per sample;
    back to back, and with ``paced_n`` > 0 that many more samples one per ``paced_s``
    (:func:`paced_cost`).
    """
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from nodes.estimator_node import build_node, config_params
    from nodes.ros.msgs import s_to_stamp
    import nodes.estimator.core as core
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    real = core.build_powertrain
    if config.startswith(STUB):
        core.build_powertrain = lambda cfg: stub_powertrain(real(cfg))
    params = config_params(config[len(STUB):] if config.startswith(STUB) else config)
    params['node.speed_type'] = 'twist'
    try:
        # inputs of its own: _on_speed drains the real subscription, which would take the
        # samples of any other process publishing vehicle/speed in the same ROS domain
        own = f'/bench_callback_{os.getpid()}'
        node = build_node(context=ctx, params=params, node_name='bench_callback',
                          cli_args=['--ros-args', '-r', f'vehicle/speed:={own}/speed',
                                    '-r', f'vehicle/slope:={own}/slope'])
    finally:
        core.build_powertrain = real
    try:
        t, v = speed_profile(n + paced_n, 1000.0)
        msgs = []
        for k in range(n + paced_n):
            m = TwistStamped()
            m.header.stamp = s_to_stamp(t[k] + (1000.0 if k >= n else 0.0))
            m.twist.linear.x = float(v[k])
            msgs.append(m)
        from rclpy.serialization import serialize_message
        read = node._read_speed            # the subscription takes bytes (node.raw_speed)
        given = [serialize_message(m) for m in msgs] if read is not None else msgs
        given, paced = given[:n], given[n:]
        msgs = msgs[:n]
        cost = np.empty(n)
        for k, m in enumerate(given):
            t0 = time.perf_counter_ns()
            node._on_speed(m)
            cost[k] = (time.perf_counter_ns() - t0) / 1e3
        cost = cost[n // 10:]                        # skip warm-up
        res = {'config': config, 'callback_median_us': float(np.median(cost)),
               'callback_p99_us': float(np.percentile(cost, 99))}
        if paced_n:
            res.update(paced_cost(node, paced, paced_s))
        for size in (10, 50):          # a backlog taken at once (adaptive batching)
            per = []
            for i in range(0, n - size + 1, size):
                batch = ([read(b) for b in given[i:i + size]] if read is not None
                         else msgs[i:i + size])
                stamps = [t[k] + 1000.0 * size for k in range(i, i + size)]   # new segment
                t0 = time.perf_counter_ns()
                node._speed_many(batch, stamps, None, node.now_s())
                per.append((time.perf_counter_ns() - t0) / 1e3 / size)
            res[f'batch{size}_per_sample_median_us'] = float(np.median(per[2:]))
        return res
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def table(report):
    """The results as a markdown table."""
    lines = ['| powertrain | executor | input QoS | rate [Hz] | duration [s] | sent | lost '
             '| median [µs] | p99 [µs] | max [µs] | estimator CPU [% of a core] | load |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in report['results']:
        lines.append(
            f'| {r["config"]} | {r.get("executor", "single")} | {r["input_reliability"]} '
            f'| {r["rate_hz"]:g} '
            f'| {r["duration_s"]:g} | {r["sent"]} | {r["lost"]} ({r["loss_pct"]:.2f} %) '
            f'| {r["latency_median_us"]:.0f} | {r["latency_p99_us"]:.0f} '
            f'| {r["latency_max_us"]:.0f} | {r["estimator_cpu_pct"]:.0f} '
            f'| {"–".join(f"{x:.1f}" for x in r.get("load_average_1min", ()))} |')
    if report.get('callback'):
        lines += ['', '| powertrain | speed callback in-process, median [µs] | p99 [µs] '
                  '| per sample in batches of 10 [µs] | of 50 [µs] '
                  '| one per 10 ms: CPU median / p99 [µs] | to first publish [µs] '
                  '| to last publish [µs] |', '|---|---|---|---|---|---|---|---|']
        for c in report['callback']:
            nan = math.nan
            lines.append(f'| {c["config"]} | {c["callback_median_us"]:.0f} '
                         f'| {c["callback_p99_us"]:.0f} '
                         f'| {c.get("batch10_per_sample_median_us", nan):.0f} '
                         f'| {c.get("batch50_per_sample_median_us", nan):.0f} '
                         f'| {c.get("paced_cpu_median_us", nan):.0f} / '
                         f'{c.get("paced_cpu_p99_us", nan):.0f} '
                         f'| {c.get("paced_to_first_publish_median_us", nan):.0f} '
                         f'| {c.get("paced_to_last_publish_median_us", nan):.0f} |')
    m = report['machine']
    load = ', '.join(f'{x:.1f}' for x in report.get('load_average', ()))
    lines.append(f'\nMachine: {m["cpu"]}, {m["cores"]} cores, Python {m["python"]}; load '
                 f'average at the end {load}.')
    return '\n'.join(lines)


def busy_loop():
    """A process that only burns CPU (``--load-procs``: the machine under load)."""
    x = 0
    while True:
        x += 1


def start_load(n):
    """``n`` busy-loop processes; returns their Popen objects."""
    return [subprocess.Popen([sys.executable, str(Path(__file__).resolve()), '--busy-loop'])
            for _ in range(n)]


def relay_spread(rows):
    """Per relay config and rate: the p99 of its runs in run order and how far they spread.

    ``spread_us`` = max - min of the runs' p99; ``adjacent_us``: |difference| of each two
    consecutive runs (the resolution of a comparison against one run before and one after).
    """
    groups = {}
    for r in sorted(rows, key=lambda r: r.get('seq', 0)):
        if is_relay(r['config']):
            groups.setdefault((r['config'], r['rate_hz'], r['duration_s']), []).append(
                r['latency_p99_us'])
    out = []
    for (config, rate, dur), p99 in groups.items():
        adj = [abs(b - a) for a, b in zip(p99, p99[1:])]
        out.append({'config': config, 'rate_hz': rate, 'duration_s': dur, 'runs': len(p99),
                    'p99_us': p99, 'spread_us': max(p99) - min(p99),
                    'adjacent_us': adj,
                    'adjacent_median_us': float(np.median(adj)) if adj else math.nan})
    return out


def ratios(rows):
    """Per case: p99 and median against the relays of the same round and rate.

    Every case but the bare relay against the bare relay (``relay``: one topic); a node
    case NAME also against ``relay:NAME`` of the same round when it ran (``relay_k_*``: its
    first topic against the peer's first, its last against the peer's last; NaN without
    one). ``relay:NAME`` rows are cases too: what NAME's messages cost without physics.
    """
    nan = math.nan
    relay = {(r['round'], r['rate_hz']): r for r in rows if r['config'] == RELAY}
    peer = {(r['round'], r['rate_hz'], r['config'][len(RELAY_OF):]): r for r in rows
            if r['config'].startswith(RELAY_OF)}
    out = []
    for r in rows:
        if r['config'] == RELAY:
            continue
        b = relay.get((r['round'], r['rate_hz']))
        k = None if is_relay(r['config']) else peer.get(
            (r['round'], r['rate_hz'], r['config']))
        if b is None and k is None:
            continue
        b99 = b['latency_p99_us'] if b else nan
        bmed = b['latency_median_us'] if b else nan
        last = r.get('last_latency_p99_us', nan)
        k99 = k['latency_p99_us'] if k else nan
        klast = k.get('last_latency_p99_us', nan) if k else nan
        out.append({'round': r['round'], 'config': r['config'], 'executor': r['executor'],
                    'rate_hz': r['rate_hz'], 'lost': r['lost'],
                    'p99_us': r['latency_p99_us'], 'relay_p99_us': b99,
                    'p99_minus_relay_us': r['latency_p99_us'] - b99,
                    'p99_ratio': r['latency_p99_us'] / b99,
                    'last_topic': r.get('last_topic'),
                    'last_p99_minus_relay_us': last - b99,
                    'last_p99_ratio': last / b99,
                    'median_ratio': r['latency_median_us'] / bmed,
                    'relay_k_p99_us': k99, 'relay_k_last_p99_us': klast,
                    'p99_minus_relay_k_us': r['latency_p99_us'] - k99,
                    'last_p99_minus_relay_k_last_us': last - klast,
                    'load': r['load_average_1min']})
    return out


def ratio_table(rat):
    """Markdown table of :func:`ratios`."""
    lines = ['| round | node | executor | rate [Hz] | lost | p99 [µs] | relay p99 [µs] '
             '| p99 − relay [µs] | p99 / relay | median / relay '
             '| last topic: p99 − relay [µs] (p99 / relay) | load |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for r in rat:
        kk = ''
        if math.isfinite(r.get('relay_k_p99_us', math.nan)):
            kk = (f' (relay:{r["config"]}: {r["p99_minus_relay_k_us"]:+.0f} / last '
                  f'{r["last_p99_minus_relay_k_last_us"]:+.0f})')
        lines.append(f'| {r["round"]} | {r["config"]}{kk} | {r["executor"]} | {r["rate_hz"]:g} '
                     f'| {r["lost"]} | {r["p99_us"]:.0f} | {r["relay_p99_us"]:.0f} '
                     f'| {r["p99_minus_relay_us"]:+.0f} | {r["p99_ratio"]:.2f} '
                     f'| {r["median_ratio"]:.2f} '
                     f'| {r.get("last_topic") or "–"}: '
                     f'{r.get("last_p99_minus_relay_us", math.nan):+.0f} '
                     f'({r.get("last_p99_ratio", math.nan):.2f}) '
                     f'| {"–".join(f"{x:.1f}" for x in r["load"])} |')
    return '\n'.join(lines)


WITHIN_US = 500.0   # issue #14: the node's p99 within 0.5 ms of a bare relay's


def case_plan(configs, rates, executors, reliable, repeat, paired, peer='one'):
    """The cases in the order they run: (round, config, rate, reliable, executor) tuples.

    Unpaired: per round every config (``relay`` included, if given) at every rate, as
    before. ``paired``: per round and rate a relay run right before and right after every
    node case; a relay between two node cases of the same rate (also across rounds) serves
    as the after of one and the before of the next. Per round and rate the best-effort cases
    come first, then (``reliable``, 1 kHz only) the reliable ones, each with relays of its own
    input QoS; the relay always runs with the single-threaded executor. ``peer`` (paired
    only): ``one``, the bare relay of one topic around every case; ``node``, the relay of the
    case's own outputs (``relay:NAME``) around case NAME (not shared between configs).
    """
    def variants(config, rate):
        rel = [False, True] if (reliable and rate >= 1000) else [False]
        return [(r, e) for r in rel for e in (executors if not is_relay(config)
                                              else ['single'])]

    plan = []
    if not paired:
        for rnd in range(repeat):
            for config in configs:
                for rate in rates:
                    plan += [(rnd, config, rate, r, e) for r, e in variants(config, rate)]
        return plan
    if peer not in ('one', 'node'):
        raise ValueError(f'paired rounds take one peer (one or node), not {peer!r}')
    nodes = [c for c in configs if not is_relay(c)]
    for rnd in range(repeat):
        for rate in rates:
            for rel in ([False, True] if (reliable and rate >= 1000) else [False]):
                for config in nodes:
                    relay = RELAY if peer == 'one' else RELAY_OF + _split(config)[1]
                    for ex in executors:
                        prev = plan[-1] if plan else None
                        if prev is None or prev[1:4] != (relay, rate, rel):
                            plan.append((rnd, relay, rate, rel, 'single'))
                        plan.append((rnd, config, rate, rel, ex))
                        plan.append((rnd, relay, rate, rel, 'single'))
    return plan


def paired_ratios(rows, within_us=WITHIN_US):
    """Per node case: its p99 against the relay runs right before and right after it.

    ``rows`` in the order they ran (sorted by ``seq`` where given). The relays of a case are
    its immediate neighbours in that order, and only if they are relay runs at the same
    rate and input QoS (the bare relay, or ``relay:NAME`` for case NAME); a case missing
    either (an interrupted run, an unpaired plan) gets NaN for the comparison and ``paired``
    False. Reported: both relay p99s, their mean, the node's p99 (first and last topic)
    minus that mean (the last topic against the mean of the relays' last topics when both
    relays publish the node's outputs: ``relay_last_mean_p99_us``), and the spread
    |after - before| of the two relay p99s (the resolution of that comparison). ``clean``:
    neither the case nor either of its relays had a driver stall (``driver_stalls`` 0), the
    only cases :func:`paired_summary` counts; ``within``: clean and the first topic's p99 - mean <=
    ``within_us`` (``last_within`` the same for the last topic).
    """
    order = sorted(range(len(rows)), key=lambda i: (rows[i].get('seq', i), i))
    rows = [rows[i] for i in order]
    nan = math.nan

    def qos(r):
        return (r.get('input_reliability') or '').split(',')[0]

    def relay_at(j, case):
        peers = (RELAY, RELAY_OF + _split(case['config'])[1])
        if 0 <= j < len(rows) and rows[j]['config'] in peers and \
                rows[j]['rate_hz'] == case['rate_hz'] and qos(rows[j]) == qos(case):
            return rows[j]
        return None

    out = []
    for j, r in enumerate(rows):
        if is_relay(r['config']):
            continue
        before, after = relay_at(j - 1, r), relay_at(j + 1, r)
        b99 = before['latency_p99_us'] if before else nan
        a99 = after['latency_p99_us'] if after else nan
        mean = (b99 + a99) / 2.0
        first = r['latency_p99_us'] - mean
        # a relay of the case's own outputs: its last topic against the relays' last
        peer_last = [x.get('last_latency_p99_us') if x and x.get('last_topic') else None
                     for x in (before, after)]
        last_mean = (sum(peer_last) / 2.0 if None not in peer_last else mean)
        last = r.get('last_latency_p99_us', nan) - last_mean
        stalls = [x.get('driver_stalls', 0) for x in (r, before, after) if x is not None]
        paired = before is not None and after is not None
        clean = paired and all(s == 0 for s in stalls)
        out.append({
            'round': r.get('round'), 'seq': r.get('seq', j), 'config': r['config'],
            'executor': r.get('executor', 'single'),
            'input_reliability': r.get('input_reliability'), 'rate_hz': r['rate_hz'],
            'lost': r['lost'], 'driver_stalls': r.get('driver_stalls', 0),
            'peer': (before or after or {}).get('config'),
            'relay_last_mean_p99_us': last_mean,
            'relay_before_seq': before.get('seq', j - 1) if before else None,
            'relay_after_seq': after.get('seq', j + 1) if after else None,
            'relay_stalls': [x.get('driver_stalls', 0) if x else None
                             for x in (before, after)],
            'p99_us': r['latency_p99_us'], 'relay_before_p99_us': b99,
            'relay_after_p99_us': a99, 'relay_mean_p99_us': mean,
            'relay_spread_us': abs(a99 - b99), 'p99_minus_relay_mean_us': first,
            'last_topic': r.get('last_topic'),
            'last_p99_us': r.get('last_latency_p99_us', nan),
            'last_p99_minus_relay_mean_us': last,
            'paired': paired, 'clean': clean,
            'within': bool(clean and first <= within_us),
            'last_within': bool(clean and r.get('last_topic') and last <= within_us),
            'load': r.get('load_average_1min')})
    return out


def paired_summary(pairs, within_us=WITHIN_US):
    """Per case (config, executor, input QoS, rate) over its rounds of :func:`paired_ratios`.

    The p99 - adjacent relay mean of every round (first and last topic), the relay spreads,
    and how many of the clean rounds (no driver stall in the case or its two relays) are
    within ``within_us``; rounds not clean are counted (``stalled``), not judged. NaN
    comparisons (a relay run missing) are not clean.
    """
    groups = {}
    for p in pairs:
        key = (p['config'], p['executor'], p['input_reliability'], p['rate_hz'])
        groups.setdefault(key, []).append(p)
    out = []
    for (config, ex, rel, rate), ps in groups.items():
        clean = [p for p in ps if p['clean']]
        has_last = bool(ps[0].get('last_topic'))
        out.append({
            'config': config, 'executor': ex, 'input_reliability': rel, 'rate_hz': rate,
            'peer': ps[0].get('peer'), 'rounds': len(ps), 'clean': len(clean),
            'stalled': sum(1 for p in ps if p['paired'] and not p['clean']),
            'unpaired': sum(1 for p in ps if not p['paired']),
            'lost': sum(p['lost'] for p in ps),
            'p99_minus_relay_mean_us': [p['p99_minus_relay_mean_us'] for p in ps],
            'last_topic': ps[0].get('last_topic'),
            'last_p99_minus_relay_mean_us': [p['last_p99_minus_relay_mean_us'] for p in ps],
            'relay_spread_us': [p['relay_spread_us'] for p in ps],
            'within_us': within_us,
            'within': sum(1 for p in clean if p['within']),
            'last_within': sum(1 for p in clean if p['last_within']) if has_last else None})
    return out


def paired_table(pairs, summary):
    """Markdown tables of :func:`paired_ratios` and :func:`paired_summary`."""
    lines = ['| round | node | executor | rate [Hz] | lost | p99 [µs] '
             '| relay p99 before / after [µs] | spread [µs] | p99 − relay mean [µs] '
             '| last topic: p99 − relay mean [µs] | stalls (case; relays) | clean |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for p in pairs:
        lines.append(f'| {p["round"]} | {p["config"]} | {p["executor"]} | {p["rate_hz"]:g} '
                     f'| {p["lost"]} | {p["p99_us"]:.0f} '
                     f'| {p["relay_before_p99_us"]:.0f} / {p["relay_after_p99_us"]:.0f} '
                     f'| {p["relay_spread_us"]:.0f} | {p["p99_minus_relay_mean_us"]:+.0f} '
                     f'| {p.get("last_topic") or "–"}: '
                     f'{p["last_p99_minus_relay_mean_us"]:+.0f} '
                     f'| {p["driver_stalls"]}; '
                     f'{"/".join("–" if s is None else str(s) for s in p["relay_stalls"])} '
                     f'| {"yes" if p["clean"] else "no"} |')
    lines += ['', '| node | executor | rate [Hz] | rounds (clean) | lost '
              '| p99 − relay mean per round [µs] | last topic [µs] | relay spread [µs] '
              '| within 0.5 ms: first / last topic |', '|---|---|---|---|---|---|---|---|---|']

    def ms(xs):
        return ', '.join(f'{x:+.0f}' for x in xs)
    for s in summary:
        last = '–' if s['last_within'] is None else s['last_within']
        lines.append(f'| {s["config"]} | {s["executor"]} | {s["rate_hz"]:g} '
                     f'| {s["rounds"]} ({s["clean"]}) | {s["lost"]} '
                     f'| {ms(s["p99_minus_relay_mean_us"])} '
                     f'| {ms(s["last_p99_minus_relay_mean_us"])} '
                     f'| {", ".join(f"{x:.0f}" for x in s["relay_spread_us"])} '
                     f'| {s["within"]} / {last} of {s["clean"]} |')
    return '\n'.join(lines)


def main(argv=None):
    """Run the cases, print the table, write the JSON."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--quick', action='store_true', help='3 s per case')
    p.add_argument('--full', dest='quick', action='store_false', help='default')
    p.add_argument('--duration-s', type=float, default=None,
                   help='seconds per 1 kHz case (default 60; 100 Hz cases: min(this, 20))')
    p.add_argument('--duration-100hz-s', type=float, default=None,
                   help='seconds per case below 1 kHz (default min(--duration-s, 20))')
    p.add_argument('--rates', type=float, nargs='+', default=[100.0, 1000.0])
    p.add_argument('--configs', nargs='*', default=['icev_compact', 'bev_compact'],
                   help='node configs (none, with --baseline: relay runs only, e.g. their '
                        'spread between rounds)')
    p.add_argument('--reliable', action='store_true',
                   help='also run each 1 kHz case with reliable input QoS')
    p.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='extra estimator parameter for every case '
                        '(e.g. node.qos.input_depth:=1000)')
    p.add_argument('--baseline', action='store_true',
                   help='also measure a bare rclpy relay node (no physics) for reference')
    p.add_argument('--paired', action='store_true',
                   help='run the relay right before and right after every node case and '
                        'compare each case with those two runs (implies --baseline)')
    p.add_argument('--relay-topics', choices=('one', 'node', 'both'), default='one',
                   help='the relay peer (with --baseline/--paired): one (the bare relay of '
                        'one Float64, default), node (a bare relay of each node\'s own '
                        'outputs, relay:NAME: the same topics, types and order, the speed '
                        'copied, no physics), both (unpaired rounds only)')
    p.add_argument('--simultaneous', action='store_true',
                   help='also run each config NAME at the same time as its relay:NAME on the '
                        'same driver (shown as sim:NAME; the relay started first in odd '
                        'rounds): both measured on the same samples')
    p.add_argument('--sim-self', action='store_true',
                   help='with --simultaneous: also two relay:NAME at once (sim:relay:NAME), '
                        'the resolution of the simultaneous comparison')
    p.add_argument('--receiver-poll-ms', type=float, default=0.0,
                   help='the receiver sleeps this long between sweeps of takes instead of '
                        'waking per message (0: its wait set, default); wire latency only')
    p.add_argument('--serve-relay', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--topics', nargs='+', help=argparse.SUPPRESS)
    p.add_argument('--battery-topic', help=argparse.SUPPRESS)
    p.add_argument('--executor', nargs='+', choices=('single', 'events'), default=['single'],
                   help="estimator's executor(s): single (default) and/or events")
    p.add_argument('--callback-only', action='store_true',
                   help='only the in-process callback cost (no DDS cases); VE_BENCH_TREE=DIR '
                        'takes the node from another source tree')
    p.add_argument('--paced-samples', type=int, default=500,
                   help='in-process callback also called this many times one per 10 ms '
                        '(cold caches, as at 100 Hz); 0 = off')
    p.add_argument('--stub-model', action='store_true',
                   help='also run each config with its powertrain chain stubbed to ~zero cost '
                        '(shown as stub:NAME): what the node costs around the model')
    p.add_argument('--before-tree', metavar='DIR',
                   help='also run each config from another source tree (e.g. a checkout of '
                        'the previous version), shown as before:NAME, in the same rounds')
    p.add_argument('--repeat', type=int, default=1,
                   help='rounds over all cases (ratios against the relay of the same round)')
    p.add_argument('--load-procs', type=int, default=0,
                   help='busy-loop processes running during the DDS cases (a loaded machine)')
    p.add_argument('--busy-loop', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--trace', metavar='DIR',
                   help='trace the node and relay processes (node_trace.py: executor waits, '
                        'callbacks, step, publishes, timers, GC; single executor only) and '
                        'break every sample\'s latency down into phases; npz files in DIR')
    p.add_argument('--out', default=str(DEFAULT_OUT), help='JSON output path')
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['--serve-stub']:
        return serve_stub(argv[1:])
    if argv[:1] == ['--serve-traced']:
        return serve_traced(argv[1:])
    if argv[:1] == ['--serve-receiver']:
        return serve_receiver(int(argv[1]), argv[2], argv[3] or None, int(argv[4]),
                              float(argv[5]) if len(argv) > 5 else 0.0,
                              argv[6] if len(argv) > 6 else '')
    a = p.parse_args(argv)
    if a.serve_relay:
        return serve_relay(a.topics, a.battery_topic)
    if a.busy_loop:
        return busy_loop()
    configs = list(a.configs)
    if a.stub_model:
        configs = [x for c in configs for x in (c, STUB + c)]
    if a.before_tree:
        configs = [x for c in configs for x in (BEFORE + c, c)]
    if a.paired and a.relay_topics == 'both':
        p.error('--paired takes --relay-topics one or node')
    if (a.baseline or a.paired) and not a.paired:      # paired: case_plan puts the relays
        if a.relay_topics != 'one':                     # relay:NAME right before NAME
            configs = [x for c in configs for x in (RELAY_OF + _split(c)[1], c)]
        if a.relay_topics != 'node':
            configs = [RELAY] + configs
    if a.simultaneous:
        configs = [x for c in configs for x in (
            (c,) if is_relay(c) else (c, SIM + c) + (
                (SIM + RELAY_OF + _split(c)[1],) if a.sim_self else ()))]
    dur = a.duration_s if a.duration_s is not None else (3.0 if a.quick else 60.0)
    rows = []
    callback = [callback_cost(c, paced_n=a.paced_samples) for c in configs
                if not is_relay(c) and not c.startswith((BEFORE, SIM))]
    report = {'benchmark': 'node_latency', 'machine': machine(),
              'command': ' '.join(sys.argv), 'load_procs': a.load_procs,
              'ros_python_check_fields': 'unset (rclpy default; was '
              f'{CHECK_FIELDS!r} in the calling environment)',
              'load_average': os.getloadavg(), 'results': rows, 'callback': callback}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    load = start_load(a.load_procs) if a.load_procs and not a.callback_only else []
    try:
        plan = [] if a.callback_only else case_plan(
            configs, a.rates, a.executor, a.reliable, a.repeat, a.paired,
            a.relay_topics if a.paired else 'one')
        for seq, (rnd, config, rate, rel, ex) in enumerate(plan):
            d = dur if rate >= 1000 else (min(dur, 20.0) if a.duration_100hz_s is None
                                          else a.duration_100hz_s)
            tr = None
            if a.trace:
                Path(a.trace).mkdir(parents=True, exist_ok=True)
                tr = Path(a.trace).resolve() / (
                    (f's{seq}_' if a.paired else '') +
                    f'r{rnd}_{config.replace(":", "_")}_{int(rate)}_{ex}.npz')
            r = run_case(config, rate, d, rel, a.param if not is_relay(config) else (), ex,
                         a.before_tree, tr, a.receiver_poll_ms / 1e3, rnd % 2 == 1)
            r['round'] = rnd
            if a.paired:
                r['seq'] = seq
            rows.append(r)
            print(f'[{rnd}{f"/{seq}" if a.paired else ""}] {config} {rate:g} Hz '
                  f'{"reliable" if rel else "best_effort"} {ex}: median '
                  f'{r["latency_median_us"]:.0f} µs, p99 '
                  f'{r["latency_p99_us"]:.0f} µs (last topic '
                  f'{r.get("last_topic") or "-"}: p99 '
                  f'{r.get("last_latency_p99_us", math.nan):.0f} µs, '
                  f'{r.get("last_received", 0)} matched), lost {r["lost"]}/'
                  f'{r["expected_outputs"]}, CPU {r["estimator_cpu_pct"]:.0f} %, '
                  f'load {r["load_average_1min"][1]:.1f}, driver publish max '
                  f'{r["driver_publish_max_us"]:.0f} µs, stalls {r["driver_stalls"]}',
                  file=sys.stderr)
            out.write_text(json.dumps(report, indent=1))     # after every case
    finally:
        for proc in load:
            proc.kill()
            proc.wait()
    report['load_average'] = os.getloadavg()
    if a.paired:      # vs_relay (one relay per round) would take any relay of the round
        report['paired'] = paired_ratios(rows)
        report['paired_summary'] = paired_summary(report['paired'])
    else:
        report['vs_relay'] = ratios(rows)
    out.write_text(json.dumps(report, indent=1))
    print(table(report))
    if report.get('vs_relay'):
        print()
        print(ratio_table(report['vs_relay']))
    if report.get('paired'):
        print()
        print(paired_table(report['paired'], report['paired_summary']))
    report['relay_spread'] = relay_spread(rows)
    out.write_text(json.dumps(report, indent=1))
    for sp in report['relay_spread']:
        if sp['runs'] > 1:
            print(f'\n{sp["config"]} at {sp["rate_hz"]:g} Hz, {sp["duration_s"]:g} s: p99 of '
                  f'{sp["runs"]} runs {", ".join(f"{x:.0f}" for x in sp["p99_us"])} µs; spread '
                  f'{sp["spread_us"]:.0f} µs, adjacent runs differ by median '
                  f'{sp["adjacent_median_us"]:.0f} µs')
    if any(r.get('simultaneous') for r in rows):
        print()
        print(simultaneous_table(rows))
    if any(r.get('last_split') for r in rows):
        print()
        print(split_table(rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
