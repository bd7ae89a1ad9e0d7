"""Lock-stepped bag player: a bag into the live ``energy_estimator`` over DDS, outputs recorded.

Pure Python, no ``ros2 bag``: the bag is read with rosbags and every message is published as
its raw CDR bytes through an rclpy publisher (``Publisher.publish`` accepts ``bytes``), with
``/clock`` carrying the bag time (the node runs with ``use_sim_time``).

Lock-step, so nothing is lost at any speed-up: the node is built in this process on its own
context (:func:`nodes.estimator_node.build_node`) and the player counts the node's subscription
callbacks and publications. For each bag time stamp it publishes ``/clock`` and waits until the
node's time source has taken it, then each message (inputs before the speed sample, as they
would arrive from sensors) and waits until the node's callback for that topic has run, and
after a speed sample waits until the recorder has received everything the node published.
Topics, QoS depth and reliability cannot drop anything in between, and ``--rate`` only slows
the loop down to a multiple of real time (0: as fast as the lock-step goes).
"""
from dataclasses import dataclass, field
import importlib
import itertools
import os
from pathlib import Path
import time

from nodes.bags import bag_io
from nodes.bags.bag_io import BagError

SPEED_TYPE_PARAM = {'std_msgs/msg/Float64': 'float64',
                    'geometry_msgs/msg/TwistStamped': 'twist',
                    'nav_msgs/msg/Odometry': 'odometry'}
SLOPE_TYPE_PARAM = {'std_msgs/msg/Float64': 'float64', 'sensor_msgs/msg/Imu': 'imu'}
SKIP_RECORD = ('/rosout', '/parameter_events', '/diagnostics')


_REPLAYS = itertools.count()


class ReplayError(RuntimeError):
    """The node did not take a message in time (or could not be started)."""


@dataclass
class ReplayResult:
    """Summary of the node after the replay, a report (counts, notes, timing), files."""

    summary: dict
    report: dict
    files: dict = field(default_factory=dict)


def _msg_class(msgtype):
    pkg, sub, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{sub}'), name)


def _qualified(topic):
    return topic if topic.startswith('/') else '/' + topic


class _Counter:
    """Wrap a callable, counting calls."""

    def __init__(self, fn):
        self.fn = fn
        self.n = 0

    def __call__(self, *args, **kw):
        try:
            return self.fn(*args, **kw)
        finally:
            self.n += 1

    def tick(self):
        """Count a call made without this wrapper (an observed publish)."""
        self.n += 1


def node_type_params(connections):
    """``node.speed_type`` / ``node.slope_type`` matching the bag's message types."""
    params = {}
    for c in connections:
        topic = c.topic.lstrip('/')
        if topic == 'vehicle/speed' and c.msgtype in SPEED_TYPE_PARAM:
            params['node.speed_type'] = SPEED_TYPE_PARAM[c.msgtype]
        if topic == 'vehicle/slope' and c.msgtype in SLOPE_TYPE_PARAM:
            params['node.slope_type'] = SLOPE_TYPE_PARAM[c.msgtype]
    return params


class Player:
    """Lock-stepped player around a node already built on ``context``.

    ``node`` must subscribe to its inputs and publish its outputs (an ``EstimatorNode``);
    the player adds a helper node with the input publishers, ``/clock`` and the recorder;
    ``sink(topic, msgtype, t_ns, raw)`` receives every recorded output (streamed, so memory
    does not grow with the bag).
    """

    def __init__(self, context, node, timeout_s=10.0, name='vehicle_energy_player',
                 executor=None, sink=None):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self.context = context
        self.node = node
        self.timeout_s = float(timeout_s)
        self.qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.RELIABLE)
        self.helper = Node(name, context=context, start_parameter_services=False,
                           enable_rosout=False)
        self.clock_pub = self.helper.create_publisher(Clock, '/clock', self.qos)
        self.clock_cls = Clock
        self.executor = None
        if executor in (None, 'events'):
            try:        # C++ events executor: ~4x less overhead per lock-step wait
                from rclpy.experimental import EventsExecutor
                self.executor = EventsExecutor(context=context)
            except ImportError:
                pass
        if self.executor is None:
            self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(node)
        self.executor.add_node(self.helper)
        ns = node.get_namespace()
        self.ns = '' if ns == '/' else ns
        self.sub_counts = {}
        for sub in node.subscriptions:
            counter = _Counter(sub.callback)
            sub.callback = counter
            self.sub_counts[self.strip(sub.topic_name)] = (counter, sub.msg_type, sub.topic_name)
        self.pub_counts = {}
        self.sink = sink
        self.recorded = 0
        self.rec_counts = {}
        self.now_ns = 0
        # the estimator publishes its outputs through the publishers' handles: counted by
        # its observer; any other publisher (or node) by wrapping Publisher.publish
        observed = {}
        if hasattr(node, 'observe_publishes'):
            node.observe_publishes(lambda topic, data, duration_ns: observed[topic].tick())
        for pub in node.publishers:
            topic = self.strip(pub.topic_name)
            if topic in SKIP_RECORD or topic.endswith('/transition_event'):
                continue
            counter = _Counter(pub.publish)
            observed[pub.topic_name] = counter
            pub.publish = counter
            msgtype = self._type_name(pub.msg_type)
            self.pub_counts[topic] = counter
            self.rec_counts[topic] = 0
            self.helper.create_subscription(pub.msg_type, pub.topic_name,
                                            self._recorder(topic, msgtype), self.qos, raw=True)
        self.pubs = {}

    def strip(self, topic):
        """Topic name without the node's namespace (as the bag names it)."""
        if self.ns and topic.startswith(self.ns + '/'):
            return topic[len(self.ns):]
        return topic

    @staticmethod
    def _type_name(cls):
        mod = cls.__module__.split('.')
        return f'{mod[0]}/{mod[1]}/{cls.__name__}'

    def _recorder(self, topic, msgtype):
        def callback(raw):
            self.recorded += 1
            if self.sink is not None:
                self.sink(topic, msgtype, self.now_ns, bytes(raw))
            self.rec_counts[topic] += 1
        return callback

    def wait(self, predicate, what):
        """Spin until ``predicate()``; ReplayError after ``timeout_s`` without progress."""
        deadline = time.monotonic() + self.timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise ReplayError(f'timed out after {self.timeout_s:g} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def connect(self, connections):
        """Publishers for the bag connections the node subscribes to; returns notes."""
        notes = []
        for c in connections:
            topic = _qualified(c.topic)
            if topic == '/clock':
                notes.append('not replayed: the bag\'s own /clock (the player publishes the '
                             'bag time)')
                continue
            entry = self.sub_counts.get(topic)
            if entry is None:
                notes.append(f'not replayed: {c.topic} ({c.msgtype}): the node does not '
                             'subscribe to it')
                continue
            if self._type_name(entry[1]) != c.msgtype:
                notes.append(f'not replayed: {c.topic}: bag type {c.msgtype}, node expects '
                             f'{self._type_name(entry[1])}')
                continue
            self.pubs[c.id] = (topic, self.helper.create_publisher(entry[1], entry[2], self.qos))
        self.wait(lambda: all(p.get_subscription_count() > 0 for _, p in self.pubs.values())
                  and self.clock_pub.get_subscription_count() > 0
                  and all(self.node_pub_matched()), 'discovery of the node')
        return notes

    def node_pub_matched(self):
        """Yield, per recorded node publisher, whether the recorder has matched it."""
        for pub in self.node.publishers:
            if self.strip(pub.topic_name) in self.pub_counts:
                yield pub.get_subscription_count() > 0

    def outputs_received(self):
        """Whether the recorder holds everything the node has published."""
        return all(self.rec_counts[t] >= c.n for t, c in self.pub_counts.items())

    def clock(self, t_ns):
        """Publish the bag time on /clock and wait until the node's time source took it."""
        from builtin_interfaces.msg import Time
        counter = self.sub_counts.get('/clock', (None,))[0]
        before = counter.n if counter else 0
        self.now_ns = int(t_ns)
        self.clock_pub.publish(self.clock_cls(clock=Time(sec=int(t_ns) // bag_io.NS,
                                                         nanosec=int(t_ns) % bag_io.NS)))
        if counter is not None:
            self.wait(lambda: counter.n > before, f'/clock at {t_ns} ns')

    def publish(self, cid, raw):
        """Publish one raw message and wait until the node's callback has run."""
        self.publish_many([(cid, raw)])

    def publish_many(self, msgs):
        """Publish raw messages of several topics; wait until the node took every one.

        Only for messages whose processing order does not matter (inputs of one time stamp:
        each topic is a separate cache entry, and one topic's messages stay in order).
        """
        want = {}
        for cid, raw in msgs:
            topic, pub = self.pubs[cid]
            counter = self.sub_counts[topic][0]
            want.setdefault(topic, [counter, counter.n])[1] += 1
            pub.publish(bytes(raw))
        self.wait(lambda: all(c.n >= n for c, n in want.values()),
                  'the node to take ' + ', '.join(want))

    def backlog(self):
        """Outputs published by the node and not yet received by the recorder."""
        return sum(c.n - self.rec_counts[t] for t, c in self.pub_counts.items())

    def close(self):
        """Destroy the helper node and the executor (the node is the caller's)."""
        self.executor.remove_node(self.node)
        self.executor.remove_node(self.helper)
        self.helper.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)


def play(player, reader, rate=0.0, speed_topic='/vehicle/speed', max_backlog=200):
    """Play every replayable message of ``reader`` lock-stepped; returns counts."""
    conns = [c for c in reader.connections if c.id in player.pubs]
    group, group_t = [], None
    n = samples = 0
    wall0 = time.monotonic()
    t0 = None

    def flush():
        nonlocal n, samples, t0
        if not group:
            return
        if rate and rate > 0:
            t0 = group_t if t0 is None else t0
            lag = (group_t - t0) / bag_io.NS / rate - (time.monotonic() - wall0)
            if lag > 0:
                time.sleep(lag)
        player.clock(group_t)
        inputs = [m for m in group if player.pubs[m[0]][0] != speed_topic]
        if inputs:
            player.publish_many(inputs)
        for cid, raw in group:
            if player.pubs[cid][0] != speed_topic:
                continue
            player.publish(cid, raw)
            samples += 1
            if player.backlog() > max_backlog:     # outputs stay far within QoS depth
                player.wait(lambda: player.backlog() <= 0, 'the outputs of the node')
        n += len(group)
        group.clear()

    undecodable = 0
    if conns:
        for conn, t, raw in bag_io.iter_messages(reader, conns, reader.paths[0]):
            try:                # a damaged message would only fail inside the node
                reader.deserialize(raw, conn.msgtype)
            except Exception:  # noqa: BLE001 - rosbags raises several types for bad CDR
                undecodable += 1
                continue
            if t != group_t:
                flush()
                group_t = t
            group.append((conn.id, raw))
        flush()
    player.wait(lambda: player.backlog() <= 0, 'the last outputs of the node')
    return dict(messages_played=n, speed_samples=samples, undecodable=undecodable)


def replay_bag(bag, config, *, overrides=(), rate=0.0, out_dir=None, timeout_s=10.0,
               context=None, storage=None, executor=None, domain_id=None, namespace=None):
    """Replay ``bag`` through a live ``energy_estimator`` built from ``config``.

    A new rclpy context is created (DDS on loopback) unless ``context`` is given;
    ``executor`` ``'events'`` (default, rclpy's C++ EventsExecutor when available) or
    ``'single'`` (``SingleThreadedExecutor``); ``domain_id`` the DDS domain of a context
    created here (default: ``ROS_DOMAIN_ID``); ``namespace`` of the node and its topics
    (default: one unique to this replay, so that other ROS processes on the same domain
    cannot mix into the lock-step; only ``/clock`` is global). Returns a
    :class:`ReplayResult` whose summary is the node's (``OnlineEstimator.summary``).
    """
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    bag = Path(bag)
    try:
        import rclpy
        from rclpy.parameter import Parameter
        from nodes.estimator_node import build_node, config_params
    except ImportError as exc:
        raise ReplayError(f'replay needs rclpy and the energy_estimator node ({exc})') from None
    own = context is None
    if namespace is None:
        namespace = f'/vehicle_energy_replay_{os.getpid()}_{next(_REPLAYS)}'
    files = {}
    writer = None
    with bag_io.open_bag(bag) as reader:
        if out_dir is not None:
            ob = Path(out_dir) / 'replay_bag'
            ob.parent.mkdir(parents=True, exist_ok=True)
            if ob.exists():     # never delete what this run did not create
                raise BagError(f'{ob} exists already: choose a new output directory')
            st = storage or ('mcap' if any(p.suffix == '.mcap' for p in bag_io.bag_paths(bag))
                             else 'sqlite3')
            writer = bag_io.BagWriter(ob, storage=st)
            files['bag'] = str(ob)
        params = config_params(config, overrides)
        params.update(node_type_params(reader.connections))
        params.update({'node.qos.input_reliability': 'reliable', 'node.qos.input_depth': 1000,
                       'node.qos.output_depth': 1000})
        if own:
            context = rclpy.Context()
            if domain_id is None:
                rclpy.init(context=context)
            else:
                rclpy.init(context=context, domain_id=int(domain_id))
        node = player = None
        try:
            node = build_node(context=context, params=params, namespace=namespace)
            node.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])
            player = Player(context, node, timeout_s=timeout_s, executor=executor,
                            sink=writer.write_raw if writer is not None else None)
            notes = bag_io.open_notes(reader) + player.connect(reader.connections)
            if not any(topic == '/vehicle/speed' for topic, _ in player.pubs.values()):
                have = ', '.join(f'{c.topic} ({c.msgtype})' for c in reader.connections)
                raise ReplayError(f'{bag}: no speed topic the node can take (the bag has: '
                                  f'{have or "none"}; ' + '; '.join(notes) + ')')
            wall = time.monotonic()
            counts = play(player, reader, rate=rate)
            wall = time.monotonic() - wall
            duration_s = (reader.end_time - reader.start_time) / bag_io.NS
            summary = node.core.est.summary()
            counters = dict(node.core.est.state.counters)
            recorded = player.recorded
            executor_name = type(player.executor).__name__
        finally:
            if player is not None:
                player.close()
            if node is not None:
                node.destroy_node()
            if own and context.ok():
                rclpy.shutdown(context=context)
            if writer is not None:
                writer.close()
    if counts.get('undecodable'):
        notes.append(f'{counts["undecodable"]} messages could not be deserialised (damaged '
                     'bag): skipped')
    report = dict(bag=str(bag), notes=notes, wall_s=wall, executor=executor_name,
                  bag_duration_s=duration_s,
                  real_time_factor=duration_s / wall if wall > 0 else None,
                  recorded_messages=recorded, estimator_counters=counters, **counts)
    return ReplayResult(summary, report, files)


__all__ = ['BagError', 'Player', 'ReplayError', 'ReplayResult', 'play', 'replay_bag']
