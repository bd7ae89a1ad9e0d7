"""energy_estimator over DDS on loopback.

Outputs against the batch model, BatteryState, sim time, measured overrides, robustness,
diagnostics.
"""
import math

import numpy as np
import pytest

pytest.importorskip('rclpy')

from geometry_msgs.msg import Quaternion  # noqa: E402
from sensor_msgs.msg import BatteryState, Imu  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from conftest import CONFIG_DIR  # noqa: E402
from energy_models import build_powertrain, simulate, Status  # noqa: E402
from node_harness import Harness  # noqa: E402
from nodes.common.config import load_config  # noqa: E402
from nodes.common.cycles import load_cycle  # noqa: E402

pytestmark = pytest.mark.ros
CONFIGS = sorted(p.stem for p in CONFIG_DIR.glob('*.yaml')
                 if 'ros__parameters' in p.read_text())      # vehicle files, not topic maps
RTOL = 1e-9


@pytest.fixture
def h(ros_context):
    harness = Harness(ros_context)
    yield harness
    harness.close()


def udds(n=100, start=60):
    """n samples of UDDS (1 Hz) from ``start`` s: stops, accelerations, braking."""
    _, t, v, _ = load_cycle('udds')
    return t[start:start + n] - t[start], v[start:start + n]


def batch(config, t, v, slope=0.0, measured=None):
    return simulate(build_powertrain(load_config(config)), t, v, slope, measured=measured)


@pytest.mark.parametrize('config', CONFIGS)
def test_starts_with_every_config(h, config):
    node = h.start(config)
    core = node.core
    assert core.cfg['vehicle.powertrain'] == load_config(config).powertrain
    names = {n for n, _ in node.get_parameters_by_prefix('').items()}
    assert 'vehicle.mass_kg' in names and 'node.state_file' in names
    d = node.describe_parameter('vehicle.mass_kg')
    assert d.read_only and d.floating_point_range[0].from_value == 20.0
    assert 'kg' in d.description
    assert not node.describe_parameter('electrical.aux_power_w').read_only
    assert 'energy/wheel_power' in core.float_topics
    assert ('energy/fuel_power' in core.float_topics) == core.powertrain.has_engine
    assert ('energy/electric_power' in core.float_topics) == core.powertrain.has_battery
    state = core.est.state.powertrain
    assert ('energy/equivalence_factor' in core.float_topics) == \
        (getattr(state, 'equivalence_factor', None) is not None)
    assert ('cyclist/fatigue' in core.float_topics) == hasattr(state, 'fatigue')
    if config.startswith('hev'):
        assert {'energy/fuel_power', 'energy/electric_power',
                'energy/equivalence_factor'} <= set(core.float_topics)
    if config in ('bicycle', 'ebike'):
        assert {'energy/metabolic_power', 'energy/metabolic_energy',
                'cyclist/fatigue'} <= set(core.float_topics)


@pytest.mark.parametrize('config', CONFIGS)
def test_twiststamped_profile_matches_batch(h, config):
    t, v = udds(100)
    t = t + 1.7e9 + 0.25                       # epoch-like header stamps
    slope = 0.03 * np.sin(np.arange(len(t)) / 7.0)
    h.start(config, speed_type='twist')
    stamps = []
    for k in range(len(t)):
        h.send_input('vehicle/slope', Float64(data=float(slope[k])))
        status, ts = h.send_speed(v[k], t[k])
        stamps.append(ts)
        assert status == (Status.FIRST if k == 0 else Status.OK)
    ref = batch(config, np.array(stamps), v, slope)
    o = ref.outputs
    np.testing.assert_allclose(h.values('energy/wheel_power'), o['wheel_power_w'], rtol=RTOL,
                               atol=1e-9)
    core = h.node.core
    if core.has_fuel:
        np.testing.assert_allclose(h.values('energy/fuel_power'), o['fuel_power_w'], rtol=RTOL)
        np.testing.assert_allclose(h.values('energy/fuel_energy')[-1],
                                   ref.totals['fuel_energy_j'], rtol=RTOL)
    if core.has_metabolic:
        np.testing.assert_allclose(h.values('energy/metabolic_power'), o['metabolic_power_w'],
                                   rtol=RTOL, atol=1e-9)
        np.testing.assert_allclose(h.values('energy/metabolic_energy')[-1],
                                   ref.totals['metabolic_energy_j'], rtol=RTOL)
    if core.has_fatigue:
        assert h.values('cyclist/fatigue')[-1] == pytest.approx(ref.state.fatigue, rel=RTOL,
                                                                abs=1e-12)
    if core.has_zeta:
        assert h.values('energy/equivalence_factor')[-1] == pytest.approx(
            ref.state.equivalence_factor, rel=RTOL)
    if core.has_battery:
        np.testing.assert_allclose(h.values('energy/electric_power'), o['electric_power_w'],
                                   rtol=RTOL, atol=1e-9)
        np.testing.assert_allclose(h.values('energy/electric_energy'),
                                   np.cumsum(o['electric_power_w'] * o['dt_s']), rtol=RTOL)
        bs = h.received['battery/state']
        assert len(bs) == len(t) - 1
        np.testing.assert_allclose([m.percentage for m in bs], o['soc'], rtol=1e-6)
        assert core.est.state.powertrain.soc == pytest.approx(ref.state.soc, rel=RTOL)
        # header stamp of the battery state is the sample's stamp
        assert bs[-1].header.stamp.sec == int(t[-1])


def test_battery_state_fields(h):
    t, v = udds(30)
    h.start('bev_compact', node__battery_technology='lion', node__frame_id='battery')
    for k in range(len(t)):
        h.send_speed(v[k])
    h.settle()
    bs = h.received['battery/state']
    cap = load_config('bev_compact')['battery.capacity_ah']
    assert bs, 'no battery/state'
    m = bs[-1]
    assert 0.0 < m.percentage <= 1.0
    assert m.capacity == pytest.approx(cap) and m.design_capacity == pytest.approx(cap)
    assert m.charge == pytest.approx(m.percentage * cap, rel=1e-6)
    assert math.isnan(m.temperature)
    assert m.present and m.header.frame_id == 'battery'
    assert m.power_supply_technology == BatteryState.POWER_SUPPLY_TECHNOLOGY_LION
    assert m.power_supply_health == BatteryState.POWER_SUPPLY_HEALTH_GOOD
    out = h.node.core.last_outputs
    assert m.current == pytest.approx(-out['current_a'], rel=1e-6)     # < 0 discharging
    assert m.voltage == pytest.approx(out['voltage_v'], rel=1e-6)
    for m in bs:
        if m.current < -1e-3:
            assert m.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
        elif m.current > 1e-3:
            assert m.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_CHARGING
    assert any(m.current < 0 for m in bs) and any(m.current > 0 for m in bs)  # regen too


def test_sim_time_float64(h):
    t, v = udds(40)
    t = t * 0.5 + 100.0                       # 2x faster profile, sim clock from 100 s
    h.start('icev_compact', use_sim_time=True)
    for k in range(len(t)):
        h.send_clock(t[k])
        h.send_speed(v[k])
    ref = batch('icev_compact', t, v)
    np.testing.assert_allclose(h.values('energy/fuel_power'), ref.outputs['fuel_power_w'],
                               rtol=RTOL)
    np.testing.assert_allclose(h.node.core.est.state.totals['duration_s'], t[-1] - t[0])


def test_measured_torque_overrides_while_fresh(h):
    t, v = udds(40)
    t = t + 1000.0                    # a zero header stamp means "unset" (node clock used)
    cfg = 'bev_compact'
    ref0 = batch(cfg, t, v)
    torque = ref0.outputs['motor_torque_nm'] * 1.2            # a "measured" 20 % more
    speed = ref0.outputs['motor_speed_radps']
    meas_t = np.concatenate([[np.nan], torque])                # interval k uses sample k+1
    meas_w = np.concatenate([[np.nan], speed])
    meas_t[25:] = np.nan                                       # measurements stop
    meas_w[25:] = np.nan
    h.start(cfg, speed_type='twist', node__input_timeout_s=10.0)
    stamps = []
    for k in range(len(t)):
        if k < 25 and k > 0:
            h.send_input('powertrain/motor_torque', Float64(data=float(meas_t[k])))
            h.send_input('powertrain/motor_speed', Float64(data=float(meas_w[k])))
        if k == 25:
            h.node.core.cache.set_timeout(0.0, ['powertrain/motor_torque',
                                                'powertrain/motor_speed'])
        stamps.append(h.send_speed(v[k], t[k])[1])
    ref = batch(cfg, np.array(stamps), v,
                measured={'motor_torque_nm': meas_t, 'motor_speed_radps': meas_w})
    assert (ref.outputs['motor_source'][:24] == 1).all()
    assert (ref.outputs['motor_source'][24:] == 0).all()
    np.testing.assert_allclose(h.values('energy/electric_power'),
                               ref.outputs['electric_power_w'], rtol=RTOL, atol=1e-9)
    diag = h.node.core.diagnostics(h.node.now_s())
    meas = [d for d in diag if d['name'].endswith('measured inputs')][0]
    assert meas['values']['motor.source'] == 'estimated'
    assert meas['level'] == 'WARN' and 'stale' in meas['message']


def test_imu_slope_and_odometry_speed(h):
    h.start('icev_compact', speed_type='odometry', slope_type='imu')
    pitch = -0.05                                        # nose up about y: uphill
    imu = Imu(orientation=Quaternion(x=0.0, y=math.sin(pitch / 2), z=0.0,
                                     w=math.cos(pitch / 2)))
    h.send_input('vehicle/slope', imu)
    assert h.node.core.cache.inputs['slope'].value == pytest.approx(0.05)
    no_orient = Imu()
    no_orient.orientation_covariance[0] = -1.0
    h.send_input('vehicle/slope', no_orient)              # rejected as unknown, no crash
    assert h.node.core.cache.inputs['slope'].rejected == 1
    h.send_input('vehicle/slope', imu)
    assert h.send_speed(10.0, 5.0)[0] == Status.FIRST
    assert h.send_speed(11.0, 6.0)[0] == Status.OK
    assert h.node.core.last_outputs['slope_rad'] == pytest.approx(0.05)


def test_bad_inputs_never_crash_and_time_jumps_keep_totals(h):
    h.start('bev_compact', speed_type='twist', node__max_gap_s=5.0)
    seq = [(5.0, 10.0, Status.FIRST), (6.0, 11.0, Status.OK),
           (float('nan'), 12.0, Status.BAD_SPEED), (float('inf'), 12.0, Status.BAD_SPEED),
           (-3.0, 12.0, Status.BAD_SPEED), (1e6, 12.0, Status.BAD_SPEED),
           (6.0, 11.0, Status.BAD_STAMP),           # repeated stamp
           (6.0, 10.5, Status.BAD_STAMP),           # slightly backwards
           (7.0, 12.0, Status.OK),
           (7.0, 2.0, Status.TIME_JUMP),            # bag loop: back 10 s
           (8.0, 3.0, Status.OK),
           (8.0, 60.0, Status.TIME_JUMP),           # dropout
           (8.0, 61.0, Status.OK)]
    energies = []
    for v, t, want in seq:
        status, _ = h.send_speed(v, t)
        assert status == want, (v, t, status, h.node.core.last_message)
        energies.append(h.node.core.est.state.totals.get('duration_s', 0.0))
    assert energies[-1] == pytest.approx(1.0 + 1.0 + 1.0 + 1.0)   # four 1 s intervals
    h.send_input('vehicle/slope', Float64(data=float('nan')))       # rejected, counted
    h.send_input('powertrain/motor_torque', Float64(data=float('inf')))
    c = h.node.core.est.state.counters
    assert c['bad_speed'] == 4 and c['bad_stamp'] == 2 and c['time_jump'] == 2
    d = {s['name'].split(': ')[1]: s for s in h.node.core.diagnostics(h.node.now_s())}
    assert d['speed input']['level'] == 'WARN'
    assert '4 speed samples rejected' in d['speed input']['message']
    assert 'time jumps' in d['speed input']['message']
    assert d['slope input']['level'] == 'WARN'
    assert d['measured inputs']['level'] == 'WARN'
    assert h.node.context.ok()


def test_diagnostics_levels_over_dds(h):
    h.start('bev_compact', node__diagnostics_period_s=0.1, node__speed_timeout_s=0.3)
    arrays = h.received['/diagnostics']
    level = h.diagnostic
    assert h.spin(lambda: level('speed input')[0] is not None, 5.0)
    assert level('speed input')[0] == 1                      # WARN: nothing received yet
    assert level('state')[0] == 0
    for k in range(3):
        h.send_speed(10.0 + k)
    n = len(arrays)
    assert h.spin(lambda: len(arrays) > n and level('speed input')[0] == 0, 5.0)
    assert h.spin(lambda: level('speed input')[0] == 3, 5.0), level('speed input')  # STALE
    assert 'stale' in level('speed input')[1]
    h.send_speed(20.0)
    h.send_speed(float('nan'))
    assert h.spin(lambda: level('speed input')[0] == 1 and
                  'rejected' in level('speed input')[1], 5.0)
    st = [s for s in arrays[-1].status if 'powertrain' in s.name][0]
    keys = {kv.key for kv in st.values}
    assert {'soc', 'soc_min', 'soc_max'} <= keys
    assert arrays[-1].status[0].hardware_id == 'compact BEV 24 kWh'


def test_soc_window_and_clipping_reported(h):
    h.start('bev_compact', battery__soc_init=0.04, battery__max_discharge_power_w=5000.0)
    for k, v in enumerate([0.0, 5.0, 12.0, 20.0]):
        h.send_speed(v, float(k))
    d = {s['name'].split(': ')[1]: s for s in h.node.core.diagnostics(h.node.now_s())}
    pt = d['powertrain']
    assert pt['level'] == 'WARN'
    assert 'outside its window' in pt['message'] and 'battery_clipped' in pt['message']
