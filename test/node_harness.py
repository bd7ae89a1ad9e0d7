"""Test harness for the energy_estimator node: the node and a probe on one executor.

Samples are published lock-stepped (publish, spin until the node has processed it and the
probe has the outputs), so no message can be lost and results compare exactly with the
batch model.
"""
import itertools
import os

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import BatteryState, Imu
from std_msgs.msg import Float64

from conftest import spin_until
from nodes.estimator_node import build_node, config_params, make_executor
from nodes.ros.msgs import level_of, s_to_stamp, stamp_to_s

_COUNTER = itertools.count()
SPEED_MSG = {'float64': Float64, 'twist': TwistStamped, 'odometry': Odometry}


def stamp(t_s):
    """builtin_interfaces/Time of float seconds."""
    return s_to_stamp(t_s)


class Harness:
    """A probe node plus energy_estimator nodes on one SingleThreadedExecutor."""

    def __init__(self, context):
        self.context = context
        # VE_TEST_EXECUTOR=events runs the suite on rclpy's experimental EventsExecutor
        self.executor = make_executor(os.environ.get('VE_TEST_EXECUTOR', 'single'), context)
        # a namespace of its own: parallel test runs that share a ROS_DOMAIN_ID do not mix
        self.namespace = f'/vt{os.getpid()}_{next(_COUNTER)}'
        self.probe = Node('probe', context=context, namespace=self.namespace)
        self.executor.add_node(self.probe)
        self.node = None
        self.received = {}
        self.pubs = {}
        self.subs = []

    # --- node ---------------------------------------------------------------------------

    def start(self, config='bev_compact', speed_type='float64', slope_type='float64',
              **params):
        """Build the estimator with ``config`` plus flat params (dots written as '__')."""
        flat = config_params(config) if config else {}
        flat['node.speed_type'] = speed_type
        flat['node.slope_type'] = slope_type
        flat.update({k.replace('__', '.'): v for k, v in params.items()})
        # /clock is absolute: remap it into the namespace as well (see send_clock)
        self.node = build_node(context=self.context, params=flat, namespace=self.namespace,
                               cli_args=['--ros-args', '-r', f'/clock:={self.namespace}/clock'])
        self.executor.add_node(self.node)
        self._subscribe()
        self.speed_pub = self.publisher(SPEED_MSG[speed_type], 'vehicle/speed')
        self.slope_pub = self.publisher(Imu if slope_type == 'imu' else Float64,
                                        'vehicle/slope')
        assert spin_until(self.executor, self._matched, 10.0), 'DDS discovery timed out'
        return self.node

    def stop(self):
        """Destroy the estimator node (saves its state)."""
        if self.node is not None:
            self.executor.remove_node(self.node)
            self.node.destroy_node()
            self.node = None
        for s in self.subs:
            self.probe.destroy_subscription(s)
        self.subs = []

    def close(self):
        """Destroy everything."""
        self.stop()
        self.executor.shutdown(timeout_sec=1.0)
        self.probe.destroy_node()

    def publisher(self, msg_type, topic):
        """A (cached) reliable probe publisher."""
        key = (msg_type, topic)
        if key not in self.pubs:
            self.pubs[key] = self.probe.create_publisher(msg_type, topic, 50)
        return self.pubs[key]

    def _subscribe(self):
        self.received = {}
        self.n_ok = 0
        topics = [(Float64, t) for t in self.node.core.float_topics]
        if self.node.core.has_battery:
            topics.append((BatteryState, 'battery/state'))
        topics.append((DiagnosticArray, '/diagnostics'))
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for msg_type, topic in topics:
            self.received[topic] = []
            self.subs.append(self.probe.create_subscription(
                msg_type, topic, lambda m, lst=self.received[topic]: lst.append(m), qos))

    def _matched(self):
        subs_ok = all(s.get_publisher_count() > 0 for s in self.subs)
        pubs_ok = all(p.get_subscription_count() > 0 for p in
                      (self.speed_pub, self.slope_pub))
        return subs_ok and pubs_ok

    def spin(self, predicate, timeout_s=10.0):
        """Spin until ``predicate()``; returns whether it became true."""
        return spin_until(self.executor, predicate, timeout_s)

    # --- inputs -------------------------------------------------------------------------

    def processed(self):
        """Number of speed samples the estimator has seen (all statuses)."""
        return sum(self.node.core.est.state.counters.values())

    def send_speed(self, v, t_s=None, wait_outputs=True):
        """Publish one speed sample (stamped when ``t_s`` is given) and wait for it."""
        typ = self.node.core.node['node.speed_type']
        before = self.processed()
        n_out = len(self.received['energy/wheel_power'])
        msg = SPEED_MSG[typ]()
        if typ == 'float64':
            msg.data = float(v)
        elif typ == 'twist':
            msg.twist.linear.x = float(v)
        else:
            msg.twist.twist.linear.x = float(v)
        if typ != 'float64' and t_s is not None:
            msg.header.stamp = stamp(t_s)
        self.speed_pub.publish(msg)
        assert self.spin(lambda: self.processed() > before), 'speed sample not processed'
        status = self.node.core.last_status
        if status.name == 'OK':
            self.n_ok += 1
        if wait_outputs and status.name == 'OK':
            assert self.spin(lambda: len(self.received['energy/wheel_power']) > n_out)
        return status, (stamp_to_s(msg.header.stamp) if typ != 'float64' else None)

    def send_input(self, topic, msg):
        """Publish a slope/measured message and wait until the node has it cached."""
        key = 'slope' if topic == 'vehicle/slope' else topic
        st = self.node.core.cache.inputs[key]
        before = st.count + st.rejected
        pub = self.slope_pub if key == 'slope' else self.publisher(Float64, topic)
        if key != 'slope':
            assert self.spin(lambda: pub.get_subscription_count() > 0)
        pub.publish(msg)
        assert self.spin(lambda: st.count + st.rejected > before), f'{topic} not received'

    def send_clock(self, t_s):
        """Publish /clock and wait until the node's clock shows it."""
        pub = self.publisher(Clock, f'{self.namespace}/clock')
        ns = int(round(t_s * 1e9))
        pub.publish(Clock(clock=stamp(t_s)))
        assert self.spin(lambda: self.node.get_clock().now().nanoseconds == ns), 'no /clock'

    def diagnostic(self, name_part):
        """(level, message) of this node's newest ``/diagnostics`` status naming ``name_part``.

        (None, '') while no such status has been received.
        """
        for arr in reversed(self.received.get('/diagnostics', [])):
            for s in arr.status:
                if s.name.startswith(self.namespace[1:] + '/') and name_part in s.name:
                    return level_of(s), s.message
        return None, ''

    def values(self, topic):
        """Received Float64 data of ``topic`` as an array (after :meth:`settle`)."""
        self.settle()
        return np.array([m.data for m in self.received[topic]])

    def settle(self, timeout_s=10.0):
        """Spin until every output topic has one message per integrated interval."""
        n = self.n_ok
        topics = list(self.node.core.float_topics)
        if self.node.core.has_battery:
            topics.append('battery/state')
        ok = self.spin(lambda: all(len(self.received[t]) >= n for t in topics), timeout_s)
        assert ok, {t: len(self.received[t]) for t in topics}
        return n
