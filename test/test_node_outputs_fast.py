"""The node's cheap output path and its input QoS check.

Float64 and BatteryState outputs are published as CDR bytes packed with :mod:`struct`
(``nodes.ros.msgs.float64_packer``, ``BatteryStatePacker``) and the BatteryState is refilled
in place (``fill_battery_state``): each must give exactly the bytes / the message of the
ordinary path. The input subscriptions have no rclpy QoS-event handlers; publishers they
cannot hear are found from the graph (``nodes.ros.compat``) and reported in /diagnostics.
"""
import math
import random
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')

import rclpy  # noqa: E402
from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402

from node_harness import Harness  # noqa: E402
from nodes.ros import msgs as ros_msgs  # noqa: E402

pytestmark = pytest.mark.ros
EXTREME = [0.0, -0.0, 1.0, -2.5e-310, 5e-324, 1.7976931348623157e308, -math.inf, math.inf,
           123456.789, 1e-300]


def test_float64_bytes_equal_the_serializer():
    pack = ros_msgs.float64_packer()
    assert pack is not None
    rnd = random.Random(3)
    values = EXTREME + [rnd.uniform(-1e6, 1e6) for _ in range(500)] + [math.nan]
    for x in values:
        assert pack(x) == bytes(serialize_message(Float64(data=x))), x
        back = deserialize_message(pack(x), Float64).data
        assert back == x or (math.isnan(x) and math.isnan(back))


def _fields(m):
    d = {k: getattr(m, k) for k in m.get_fields_and_field_types() if k != 'header'}
    d['stamp'] = (m.header.stamp.sec, m.header.stamp.nanosec)
    d['frame_id'] = m.header.frame_id
    return {k: ('nan' if isinstance(v, float) and math.isnan(v) else
                list(v) if not isinstance(v, (str, int, float, bool, tuple)) else v)
            for k, v in d.items()}


def _random_values(rnd):
    return dict(soc=rnd.choice([rnd.random(), None, 1.2]),
                voltage_v=rnd.choice([rnd.uniform(0, 900), None, math.nan]),
                current_a=rnd.choice([rnd.uniform(-300, 300), 0.0, 5e-4, None, math.nan]),
                capacity_ah=rnd.choice([60.0, 7.5, None]),
                health=rnd.choice([None, BatteryState.POWER_SUPPLY_HEALTH_OVERVOLTAGE]))


def test_refilled_battery_state_equals_a_fresh_one():
    rnd = random.Random(5)
    reused = BatteryState(check_fields=False)
    ros_msgs.battery_state(Time(sec=1), soc=0.5, frame_id='pack', technology='lion',
                           capacity_ah=60.0, msg=reused)
    for _ in range(300):
        st = Time(sec=rnd.randrange(2 ** 31), nanosec=rnd.randrange(10 ** 9))
        v = _random_values(rnd)
        ros_msgs.fill_battery_state(reused, st, **v)
        fresh = ros_msgs.battery_state(st, frame_id='pack', technology='lion', **v)
        assert _fields(reused) == _fields(fresh)


@pytest.mark.parametrize('frame_id', ['', 'a', 'abc', 'base_link', 'battery_pack_front'])
def test_battery_state_bytes_equal_the_serializer(frame_id):
    m = BatteryState(check_fields=False)
    ros_msgs.battery_state(Time(sec=3), soc=0.5, voltage_v=300.0, current_a=10.0,
                           capacity_ah=60.0, frame_id=frame_id, technology='lipo', msg=m)
    packer = ros_msgs.battery_state_packer(m)
    assert packer is not None
    rnd = random.Random(len(frame_id))
    for _ in range(300):
        st = Time(sec=rnd.randrange(2 ** 31), nanosec=rnd.randrange(10 ** 9))
        ros_msgs.fill_battery_state(m, st, **_random_values(rnd))
        data, ref = packer.pack(m), bytes(serialize_message(m))
        assert len(data) == len(ref)
        # the patched fields are byte-exact; elsewhere both are the template's constant fields
        # (checked by the round trip below) and CDR alignment padding, whose value is
        # unspecified (one run in many saw a differing padding byte from the serialiser)
        patched = [(packer.stamp_at, packer.stamp_at + 8), (packer.block_at, packer.block_at + 32)]
        assert all(data[a:b] == ref[a:b] for a, b in patched)
        back, want = _fields(deserialize_message(data, BatteryState)), _fields(m)
        for k in ros_msgs.BatteryStatePacker.FLOATS:       # float32 fields: rounded once
            if want[k] != 'nan':
                want[k] = float(np.float32(want[k]))
        assert back == want


def test_battery_value_beyond_float32_falls_back_to_the_message():
    m = BatteryState(check_fields=False)
    ros_msgs.battery_state(Time(sec=3), soc=0.5, voltage_v=300.0, capacity_ah=60.0, msg=m)
    packer = ros_msgs.battery_state_packer(m)
    ros_msgs.fill_battery_state(m, Time(sec=4), soc=0.5, voltage_v=1e39, capacity_ah=60.0)
    assert packer.pack(m) is None          # the node then publishes the message object


@pytest.fixture
def h(ros_context):
    harness = Harness(ros_context)
    yield harness
    harness.close()


def test_outputs_over_dds_are_the_packed_values(h):
    node = h.start('bev_compact', speed_type='twist')
    assert node._float_pack is not None                    # bytes path in use
    for k in range(6):
        h.send_speed(8.0 + k, t_s=100.0 + k)
    assert node._battery_packer is not None
    h.settle()
    last = node.core.est.state
    assert h.received['energy/electric_energy'][-1].data == last.totals['battery_energy_j']
    b = h.received['battery/state'][-1]
    assert (b.header.stamp.sec, b.header.stamp.nanosec) == (105, 0)
    assert b.percentage == pytest.approx(last.powertrain.soc, rel=1e-6)      # float32
    assert b.current < 0 and b.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
    assert b.design_capacity == b.capacity > 0 and b.present


def test_inputs_have_no_event_handlers_but_a_graph_check(h):
    node = h.start('icev_compact', node__qos__input_reliability='reliable',
                   node__diagnostics_period_s=0.1)
    # one handler left: the speed subscription's message_lost (loss counting)
    assert len(list(node.waitables)) - 2 <= 1        # 2: rclpy's /parameter_events publisher
    status = h.diagnostic
    assert h.spin(lambda: status('slope input')[0] == 0, 5.0), status('slope input')
    best = h.probe.create_publisher(
        Float64, 'vehicle/slope', QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    other = rclpy.Context()          # another participant: DDS refuses two types in one
    rclpy.init(context=other)
    stranger = rclpy.create_node('stranger', context=other, namespace=h.namespace)
    wrong = stranger.create_publisher(String, 'powertrain/engine_torque', 5)
    assert h.spin(lambda: 'incompatible QoS' in status('slope input')[1] and
                  '/probe' in status('slope input')[1], 10.0), status('slope input')
    lvl, msg = status('slope input')
    assert lvl == 1 and '/probe' in msg and 'best effort publisher' in msg.lower()
    try:
        # the publisher's node name arrives with discovery, possibly after its type
        assert h.spin(lambda: 'std_msgs/msg/String' in status('measured inputs')[1] and
                      '/stranger' in status('measured inputs')[1], 10.0), \
            status('measured inputs')
        assert status('measured inputs')[0] == 1
    finally:
        stranger.destroy_publisher(wrong)
        stranger.destroy_node()
        rclpy.shutdown(context=other)
    h.probe.destroy_publisher(best)
    assert h.spin(lambda: status('slope input')[0] == 0 and
                  'String' not in status('measured inputs')[1], 10.0), status('slope input')


def test_battery_bytes_from_values_equal_the_filled_message():
    m = BatteryState(check_fields=False)
    ros_msgs.battery_state(Time(sec=3), soc=0.5, voltage_v=300.0, current_a=10.0,
                           capacity_ah=60.0, frame_id='pack', technology='lion', msg=m)
    packer = ros_msgs.battery_state_packer(m)
    rnd = random.Random(11)
    for _ in range(300):
        st = Time(sec=rnd.randrange(2 ** 31), nanosec=rnd.randrange(10 ** 9))
        v = _random_values(rnd)
        data = packer.pack_values(st, **v)
        assert data == packer.pack(ros_msgs.fill_battery_state(m, st, **v))
        back = deserialize_message(data, BatteryState)
        assert back.power_supply_technology == BatteryState.POWER_SUPPLY_TECHNOLOGY_LION
        assert back.present and back.header.frame_id == 'pack'
    assert packer.pack_values(Time(sec=4), soc=0.5, voltage_v=1e39) is None


def test_periodic_work_waits_for_the_next_sample_while_samples_stream(h):
    node = h.start('bev_compact', speed_type='twist', node__diagnostics_period_s=60.0)
    for k in range(3):
        h.send_speed(8.0 + k, t_s=100.0 + k)
    calls = []
    real = node._on_diagnostics
    node._on_diagnostics = lambda: calls.append(len(h.received['energy/wheel_power'])) or real()
    node._on_diagnostics_timer()         # samples are streaming: deferred, not run now
    assert calls == []
    n_before = len(h.received['energy/wheel_power'])
    h.send_speed(11.0, t_s=103.0)        # runs right after this sample's outputs
    assert len(calls) == 1
    assert h.spin(lambda: len(h.received.get('/diagnostics', [])) > 0)
    h.send_speed(12.0, t_s=104.0)        # done once only
    assert len(calls) == 1 and len(h.received['energy/wheel_power']) == n_before + 2
    node._last_sample_mono -= 1.0        # no sample for 1 s: the timer runs it at once
    node._on_diagnostics_timer()
    assert len(calls) == 2
    node._on_diagnostics_timer()         # still no sample: at once again
    node._last_sample_mono = time.monotonic()
    node._on_diagnostics_timer()         # a sample just now: deferred
    assert len(calls) == 3 and node._deferred
    node._on_diagnostics_timer()         # no sample for a whole period since: runs now
    assert len(calls) == 4 and not node._deferred
