"""Offline bag evaluation: round trips, storages, robustness (no DDS).

Independent checks: bags are read back with plain rosbags deserialisation and run through
``energy_models.simulate``; bags with NaNs/dropouts are fed message by message to the live
node's ROS-free core (``EstimatorCore``: the InputCache and OnlineEstimator the node uses).
"""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rosbags')

from energy_models import build_powertrain, simulate  # noqa: E402
from nodes.bags import bag_io  # noqa: E402
from nodes.bags import topics as bag_topics  # noqa: E402
from nodes.bags.synth import make_bag, resample  # noqa: E402
from nodes.common.config import load_config, read_parameters, config_path  # noqa: E402
from nodes.common.cycles import load_cycle  # noqa: E402
from nodes.bags.evaluate import evaluate_bag  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
KEYS = ('duration_s', 'distance_m', 'wheel_energy_j', 'traction_energy_j', 'braking_energy_j',
        'fuel_energy_j', 'battery_energy_j', 'soc_final', 'fuel_l_per_100km', 'kwh_per_100km',
        'equivalence_factor_final', 'metabolic_energy_j')


def close(a, b, rel=1e-9):
    """Summaries equal on every numeric key (relative tolerance)."""
    for k in KEYS:
        x, y = a.get(k), b.get(k)
        if x is None or y is None:
            assert x is None and y is None, k
        else:
            assert x == pytest.approx(y, rel=rel, abs=1e-6), k


def pt_of(name):
    return build_powertrain(load_config(name))


def read_plain(bag):
    """{topic: (bag t_ns array, values)} by plain per-message rosbags deserialisation."""
    from rosbags.highlevel import AnyReader
    out = {}
    with AnyReader([Path(bag)], default_typestore=bag_io.jazzy_typestore()) as r:
        for c, t, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            if c.msgtype == 'geometry_msgs/msg/TwistStamped':
                val = m.twist.linear.x
                t = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            elif c.msgtype == 'sensor_msgs/msg/BatteryState':
                val = m.percentage
            else:
                val = m.data
            out.setdefault(c.topic.lstrip('/'), []).append((t, val))
    return {k: (np.array([a for a, _ in v], dtype=np.int64), np.array([b for _, b in v]))
            for k, v in out.items()}


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp('bags')
    made = {}
    for cfg in ('icev_compact', 'bev_compact'):
        for storage in ('sqlite3', 'mcap'):
            made[cfg, storage] = make_bag(d / f'{cfg}_{storage}', 'udds', cfg,
                                          storage=storage, rate_hz=2.0)['bag']
    return made


@pytest.mark.parametrize('cfg', ['icev_compact', 'bev_compact'])
def test_make_bag_evaluate_equals_simulate(bags, cfg):
    bag = bags[cfg, 'sqlite3']
    pt = pt_of(cfg)
    res = evaluate_bag(bag, pt, progress=False)
    plain = read_plain(bag)
    t_ns, v = plain['vehicle/speed']
    t = t_ns * 1e-9
    slope = plain['vehicle/slope'][1]
    measured = {}
    for col, topic in (('engine_torque_nm', 'powertrain/engine_torque'),
                       ('engine_speed_radps', 'powertrain/engine_speed'),
                       ('motor_torque_nm', 'powertrain/motor_torque'),
                       ('motor_speed_radps', 'powertrain/motor_speed')):
        if topic in plain:
            tt, x = plain[topic]
            assert np.array_equal(tt, t_ns[1:])
            measured[col] = np.r_[np.nan, x]
    assert measured, 'make-bag writes machine topics for engine/electric configs'
    ref = simulate(pt, t, v, slope, measured=measured)
    close(res.summary, ref.summary)
    assert res.report['samples_used'] == len(t)
    # and the bag's samples are the linearly resampled cycle
    _, tc, vc, sc = load_cycle('udds')
    tr, vr, sr = resample(tc, vc, sc, 2.0)
    np.testing.assert_allclose(v, vr, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t - t[0], tr - tr[0], atol=1e-6)
    if cfg == 'icev_compact':
        # machine topics are the backward model's: same fuel as without them. (BEV: the
        # measured path counts the inverter standby k_m0 at standstill, the backward one
        # does not, so they differ by design of energy_models; not checked here.)
        close(res.summary, simulate(pt, t, v, slope).summary, rel=1e-6)


def test_sqlite3_and_mcap_agree(bags):
    for cfg in ('icev_compact', 'bev_compact'):
        a = evaluate_bag(bags[cfg, 'sqlite3'], pt_of(cfg), progress=False).summary
        b = evaluate_bag(bags[cfg, 'mcap'], pt_of(cfg), progress=False).summary
        close(a, b, rel=1e-12)


def test_chunking_does_not_change_results(bags):
    pt = pt_of('bev_compact')
    a = evaluate_bag(bags['bev_compact', 'mcap'], pt, progress=False).summary
    b = evaluate_bag(bags['bev_compact', 'mcap'], pt, chunk_messages=37, progress=False)
    close(a, b.summary, rel=1e-10)
    assert b.report['time_jumps'] == 0


def test_float64_fast_path_equals_rosbags():
    store = bag_io.jazzy_typestore()
    vals = np.array([0.0, -1.5, 1e300, np.nan, np.inf, 5e-324, 123.456])
    raws = bag_io.encode_float64(vals)
    for r, x in zip(raws, vals):
        ref = store.serialize_cdr(store.types[bag_io.FLOAT64](data=float(x)), bag_io.FLOAT64)
        assert bytes(ref) == r
    np.testing.assert_array_equal(bag_io.decode_float64(raws), vals)
    # a big-endian message takes the rosbags path and still decodes right
    be = store.serialize_cdr(store.types[bag_io.FLOAT64](data=2.5), bag_io.FLOAT64,
                             little_endian=False)
    assert bytes(be[:4]) != bag_io.CDR_LE
    np.testing.assert_array_equal(bag_io.decode_float64([raws[1], bytes(be)]), [-1.5, 2.5])


def _online(bag, cfg):
    """Feed a bag message by message to the node's ROS-free core; return its summary."""
    core = _online_core(bag, cfg)
    return core.est.summary(), core.est.state.counters


def _online_core(bag, cfg):
    """The node's ROS-free core after being fed a bag message by message."""
    from nodes.estimator.core import EstimatorCore, split_parameters
    vehicle, node, _ = split_parameters(read_parameters(config_path(cfg)))
    core = EstimatorCore(vehicle, node)
    store = bag_io.jazzy_typestore()
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)], default_typestore=store) as r:
        msgs = list(r.messages())
    # at equal stamps the replay delivers inputs before the speed sample (as the player does)
    msgs.sort(key=lambda m: (m[1], m[0].topic == '/vehicle/speed'))
    for c, t, raw in msgs:
        now = t * 1e-9
        x = float(r.deserialize(raw, c.msgtype).data) if False else \
            float(store.deserialize_cdr(raw, c.msgtype).data)
        topic = c.topic.lstrip('/')
        if topic == 'vehicle/speed':
            core.on_speed(x, now, now)
        elif topic == 'vehicle/slope':
            core.on_input('slope', x, now)
        else:
            core.on_input(topic, x, now)
    return core


def test_stamp_gaps_reported_like_the_live_node(tmp_path):
    """Speed samples lost before the bag: counted from the stamp gaps as the live node does.

    In the report (samples_missing, interpolated_s) and a note; none for a bag without loss.
    """
    cfg = 'bev_compact'
    clean = evaluate_bag(make_bag(tmp_path / 'clean', 'udds', cfg, rate_hz=5.0)['bag'],
                         pt_of(cfg), progress=False, node_params={})
    assert clean.report['samples_missing'] == 0 and clean.report['interpolated_s'] == 0.0
    assert not any('missing' in n for n in clean.report['notes'])
    made = make_bag(tmp_path / 'lossy', 'udds', cfg, rate_hz=5.0, dropout=0.1, seed=4)
    res = evaluate_bag(made['bag'], pt_of(cfg), progress=False, chunk_messages=500,
                       node_params={})
    rep = res.report
    # independent count: the 5 Hz grid samples absent between written speed samples
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(made['bag'])], default_typestore=bag_io.jazzy_typestore()) as r:
        conns = [c for c in r.connections if c.topic == '/vehicle/speed']
        t = np.array([ts for _, ts, _ in r.messages(connections=conns)]) * 1e-9
    k = np.round((t - t[0]) * 5.0).astype(int)          # grid index of each written sample
    absent = np.diff(k) - 1
    assert 0 < rep['samples_missing'] <= absent.sum()
    assert rep['samples_missing'] >= absent[20:].sum()   # all but the first periods judged
    assert rep['speed_gaps'] >= np.count_nonzero(absent[20:])
    np.testing.assert_allclose(rep['interpolated_s'],
                               np.sum((np.diff(t))[absent > 0]), rtol=0.05)
    assert any(f"{rep['samples_missing']} speed samples missing in {rep['speed_gaps']} "
               'stamp gaps' in n for n in rep['notes'])
    live = _online_core(made['bag'], cfg).gaps.report()         # the live node: the same
    assert (live['lost'], live['gaps']) == (rep['samples_missing'], rep['speed_gaps'])
    assert live['interpolated_s'] == pytest.approx(rep['interpolated_s'], rel=1e-12)


def test_gap_monitor_arrays_equal_one_by_one():
    """GapMonitor.intervals (evaluate) makes the decisions of interval (live) exactly."""
    from nodes.estimator.gaps import GapMonitor
    rng = np.random.default_rng(7)
    for case in range(6):
        dt = rng.choice([0.1, 0.1, 0.1, 0.1001, 0.0999], 20000)
        dt[rng.random(len(dt)) < [0.0, 0.001, 0.01, 0.05, 0.2, 0.01][case]] *= 3.0   # gaps
        if case == 5:                                     # bursts after gaps, repeated stamps
            dt[rng.random(len(dt)) < 0.01] = 0.001
            dt[rng.random(len(dt)) < 0.01] = 0.0
        t = 1000.0 + np.r_[0.0, np.cumsum(dt)]
        one, arr = GapMonitor(), GapMonitor()
        net = sum(one.interval(a, b) for a, b in zip(t[:-1], t[1:]))
        parts = np.array_split(np.arange(len(dt)), 7)
        assert sum(arr.intervals(t[p], t[p + 1]) for p in parts) == net
        assert arr.report() == one.report() and arr.period_s() == one.period_s()


@pytest.mark.parametrize('cfg', ['icev_compact', 'bev_compact', 'hev_parallel'])
def test_nans_dropouts_match_online_core(tmp_path, cfg):
    bag = make_bag(tmp_path / 'noisy', 'us06', cfg, rate_hz=2.0,
                   noise={'speed': 0.2, 'slope': 0.002, 'torque': 3.0, 'machine_speed': 2.0},
                   dropout=0.15, nan_fraction=0.05, seed=3)['bag']
    res = evaluate_bag(bag, pt_of(cfg), progress=False, chunk_messages=500,
                       node_params={})
    ref, counters = _online(bag, cfg)
    close(res.summary, ref, rel=1e-9)
    assert res.report['bad_speed'] == counters['bad_speed'] > 0
    assert res.report['intervals'] == counters['ok']


def test_out_of_order_and_twist_stamps(tmp_path):
    """TwistStamped header stamps out of order in the bag: sorted before integration."""
    _, t, v, slope = load_cycle('udds')
    t, v = t[:300], v[:300]
    pt = pt_of('bev_compact')
    store = bag_io.jazzy_typestore()
    T = store.types
    rng = np.random.default_rng(1)
    perm = np.arange(len(t))
    for i in range(0, len(t) - 3, 7):          # local swaps, as a jittery transport does
        perm[i], perm[i + 2] = perm[i + 2], perm[i]
    with bag_io.BagWriter(tmp_path / 'ooo') as w:
        for k, i in enumerate(perm):
            ns = int((100 + t[i]) * 1e9)
            msg = T['geometry_msgs/msg/TwistStamped'](
                header=T['std_msgs/msg/Header'](
                    stamp=T['builtin_interfaces/msg/Time'](sec=ns // 10**9,
                                                           nanosec=ns % 10**9),
                    frame_id='base_link'),
                twist=T['geometry_msgs/msg/Twist'](
                    linear=T['geometry_msgs/msg/Vector3'](x=float(v[i]), y=0.0, z=0.0),
                    angular=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)))
            w.write('/vehicle/speed', 'geometry_msgs/msg/TwistStamped',
                    int((100 + t[k]) * 1e9) + int(rng.integers(0, 1000)), msg)
    res = evaluate_bag(tmp_path / 'ooo', pt, progress=False, chunk_messages=50)
    ref = simulate(pt, 100 + t, v, 0.0)
    close(res.summary, ref.summary, rel=1e-9)
    assert res.report['reordered'] > 0
    assert 'vehicle/slope' in res.report['missing_topics']


def test_imu_slope_and_odometry_speed(tmp_path):
    store = bag_io.jazzy_typestore()
    T = store.types
    n = 50
    t = np.arange(n) * 1.0
    v = np.linspace(0, 20, n)
    alpha = 0.03
    pt = pt_of('icev_compact')

    def header(ns):
        return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id='base_link')
    zero = T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
    with bag_io.BagWriter(tmp_path / 'imu', storage='mcap') as w:
        for ti, vi in zip(t, v):
            ns = int((5 + ti) * 1e9)
            # nose up by alpha: rotation of -alpha about y (REP-103), q = (0, sin(-a/2), 0, cos)
            q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=float(np.sin(-alpha / 2)), z=0.0,
                                                  w=float(np.cos(alpha / 2)))
            imu = T['sensor_msgs/msg/Imu'](
                header=header(ns), orientation=q, orientation_covariance=np.zeros(9),
                angular_velocity=zero, angular_velocity_covariance=np.zeros(9),
                linear_acceleration=zero, linear_acceleration_covariance=np.zeros(9))
            w.write('/vehicle/slope', 'sensor_msgs/msg/Imu', ns, imu)
            tw = T['geometry_msgs/msg/TwistWithCovariance'](
                twist=T['geometry_msgs/msg/Twist'](
                    linear=T['geometry_msgs/msg/Vector3'](x=float(vi), y=0.0, z=0.0),
                    angular=zero), covariance=np.zeros(36))
            pose = T['geometry_msgs/msg/PoseWithCovariance'](
                pose=T['geometry_msgs/msg/Pose'](
                    position=T['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=0.0),
                    orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0,
                                                                  w=1.0)),
                covariance=np.zeros(36))
            odo = T['nav_msgs/msg/Odometry'](header=header(ns), child_frame_id='base_link',
                                             pose=pose, twist=tw)
            w.write('/vehicle/speed', 'nav_msgs/msg/Odometry', ns, odo)
            w.write('/radar/points', 'std_msgs/msg/String', ns,
                    T['std_msgs/msg/String'](data='x'))
    res = evaluate_bag(tmp_path / 'imu', pt, progress=False)
    close(res.summary, simulate(pt, 5 + t, v, alpha).summary, rel=1e-9)
    assert any('/radar/points' in n for n in res.report['notes'])


def test_custom_can_frame_type_from_bag_definition(tmp_path):
    """can_msgs/msg/Frame is not a Jazzy type: registered from the bag's own definition."""
    cantools = pytest.importorskip('cantools')
    pytest.importorskip('nodes.can.decode')
    dbc = REPO / 'config' / 'can' / 'ev_example.dbc'
    db = cantools.database.load_file(str(dbc), strict=False)
    msg = db.get_message_by_name('MOTOR_DATA')
    frame_def = bag_topics.can_msgs_frame_definition()
    store = bag_io.typestore_with({'can_msgs/msg/Frame': frame_def})
    T = store.types
    pt = pt_of('bev_compact')
    n = 120
    t = 10 + np.arange(n) * 0.5
    v = np.clip(np.sin(np.arange(n) / 15.0) * 12 + 8, 0, None)
    rng = np.random.default_rng(0)
    torque = rng.uniform(-50, 150, n).round(0)
    speed_rpm = rng.uniform(500, 6000, n).round(0)
    sig = {s.name: s for s in msg.signals}
    assert {'MotorTorque', 'MotorSpeed'} <= set(sig)
    expect_t, expect_w = [], []
    with bag_io.BagWriter(tmp_path / 'can', store=store) as w:
        for k in range(n):
            ns = int(round(t[k] * 1e9))
            values = {s.name: 0 for s in msg.signals}
            values.update(MotorTorque=torque[k], MotorSpeed=speed_rpm[k])
            data = msg.encode(values)
            dec = db.decode_message(msg.frame_id, data)
            expect_t.append(dec['MotorTorque'])
            expect_w.append(dec['MotorSpeed'] * 2 * np.pi / 60)
            frame = T['can_msgs/msg/Frame'](
                header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
                    sec=ns // 10**9, nanosec=ns % 10**9), frame_id='can0'),
                id=msg.frame_id, is_rtr=False, is_extended=msg.is_extended_frame,
                is_error=False, dlc=len(data),
                data=np.frombuffer(bytes(data).ljust(8, b'\0'), dtype=np.uint8))
            w.write('/can/rx', 'can_msgs/msg/Frame', ns, frame)
            w.write_raw('/vehicle/speed', bag_io.FLOAT64, ns, bag_io.encode_float64([v[k]])[0])
    doc = {'topics': {'vehicle/speed': 'speed_mps', 'can/rx': {
        'signal': 'can_frames', 'dbc': str(dbc),
        'map': str(REPO / 'config' / 'can' / 'ev_example_map.yaml')}}}
    tmap = bag_topics.parse_topic_map(doc)
    res = evaluate_bag(tmp_path / 'can', pt, tmap, progress=False)
    ref = simulate(pt, np.round(t * 1e9).astype(np.int64) * 1e-9, v, 0.0,
                   measured={'motor_torque_nm': np.array(expect_t),
                             'motor_speed_radps': np.array(expect_w)})
    close(res.summary, ref.summary, rel=1e-9)
    # the measured torque was used (differs from the backward estimate)
    assert res.summary['battery_energy_j'] != pytest.approx(
        simulate(pt, t, v, 0.0).summary['battery_energy_j'], rel=1e-3)


def _cli(*args):
    return subprocess.run([sys.executable, '-m', 'nodes.cli', *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def test_cli_outputs_and_json(tmp_path, bags):
    bag = bags['bev_compact', 'sqlite3']
    out = tmp_path / 'ev'
    r = _cli('evaluate', bag, '--config', 'bev_compact', '--out', out, '--json')
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)            # exactly one JSON object on stdout
    assert set(bag_topics.DEFAULT_TOPICS) and 'soc_final' in doc
    assert 'Traceback' not in r.stderr
    for f in ('summary.json', 'outputs.csv', 'outputs.parquet', 'evaluate.png'):
        assert (out / f).stat().st_size > 0, f
    table = np.genfromtxt(out / 'outputs.csv', delimiter=',', names=True)
    assert table['battery_energy_j'][-1] == pytest.approx(doc['battery_energy_j'], rel=1e-9)
    outs = read_plain(out / 'outputs_bag')
    assert outs['energy/electric_energy'][1][-1] == pytest.approx(doc['battery_energy_j'],
                                                                  rel=1e-9)
    e = outs['energy/electric_power'][1]
    assert len(e) == doc['bag_report']['intervals']
    # the output bag is MCAP by default (a sqlite3 input); --out-storage sqlite3 keeps SQLite
    assert [p.suffix for p in bag_io.bag_paths(out / 'outputs_bag')] == ['.mcap']
    out2 = tmp_path / 'ev2'
    r = _cli('evaluate', bag, '--config', 'bev_compact', '--out', out2, '--no-table',
             '--no-plot', '--out-storage', 'sqlite3')
    assert r.returncode == 0, r.stderr
    assert [p.suffix for p in bag_io.bag_paths(out2 / 'outputs_bag')] == ['.db3']
    assert (out2 / 'outputs_bag' / 'metadata.yaml').is_file()
    same = read_plain(out2 / 'outputs_bag')
    assert set(same) == set(outs) and 'battery/state' in same
    for topic, (t, v) in outs.items():
        np.testing.assert_array_equal(same[topic][0], t)
        np.testing.assert_array_equal(same[topic][1], v)
    r = _cli('evaluate', bag, '--config', 'bev_compact', '--out', tmp_path / 'ev3',
             '--out-storage', 'rosbag1')
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert 'vehicle-energy evaluate: error: argument --out-storage' in r.stderr


def test_corrupt_and_truncated_bags(tmp_path, bags):
    # a cut file (a recorder stopped before closing it) is read as far as it is intact, the
    # lost messages counted: MCAP records up to the cut, SQLite rows on the pages kept
    for storage in ('sqlite3', 'mcap'):
        src = Path(bags['icev_compact', storage])
        bad = tmp_path / f'trunc_{storage}'
        shutil.copytree(src, bad)
        f = bag_io.bag_paths(bad)[0]
        f.write_bytes(f.read_bytes()[:len(f.read_bytes()) // 3])
        r = _cli('evaluate', bad, '--config', 'icev_compact', '--json')
        assert 'Traceback' not in r.stderr
        assert r.returncode == 0, (storage, r.stderr)
        rep = json.loads(r.stdout)['bag_report']
        with bag_io.open_bag(src) as reader:
            total = sum(c.msgcount for c in reader.connections
                        if c.topic.lstrip('/') in bag_topics.DEFAULT_TOPICS)
        assert 0 < rep['messages_read'] < total
        assert rep['messages_lost'] == total - rep['messages_read']
        assert any('is damaged' in n for n in rep['notes']), rep['notes']
        assert any(f'{rep["messages_lost"]} of the {total} messages' in n
                   for n in rep['notes']), rep['notes']
        assert sorted(p.name for p in bad.iterdir()) == sorted(p.name for p in src.iterdir())
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, bag')
    r = _cli('evaluate', junk, '--config', 'icev_compact')
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    r = _cli('evaluate', tmp_path / 'nope', '--config', 'icev_compact')
    assert r.returncode == 2 and 'no such bag' in r.stderr


def test_missing_topics_reported(tmp_path):
    with bag_io.BagWriter(tmp_path / 'slope_only') as w:
        w.write_float64('/vehicle/slope', [10**10, 2 * 10**10], [0.0, 0.0])
    r = _cli('evaluate', tmp_path / 'slope_only', '--config', 'icev_compact')
    assert r.returncode == 2 and 'no speed topic' in r.stderr and 'Traceback' not in r.stderr
    with bag_io.BagWriter(tmp_path / 'speed_only') as w:
        w.write_float64('/vehicle/speed', np.arange(1, 20) * 10**9, np.full(19, 10.0))
    r = _cli('evaluate', tmp_path / 'speed_only', '--config', 'icev_compact', '--json')
    assert r.returncode == 0, r.stderr
    assert 'vehicle/slope' in r.stderr and json.loads(r.stdout)['duration_s'] == 18.0
    # node.* overrides apply to the offline alignment: a 0.5 s gap limit splits every interval
    r = _cli('evaluate', tmp_path / 'speed_only', '--config', 'icev_compact', '--json',
             '--set', 'node.max_gap_s=0.5', '--set', 'vehicle.mass_kg=1500')
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc['duration_s'] == 0.0 and doc['bag_report']['time_jumps'] == 18


def test_multiple_files_and_compression(tmp_path, bags):
    """A bag split over two storage files, and zstd-compressed bags, give the same result."""
    import yaml
    pt = pt_of('icev_compact')
    ref = evaluate_bag(bags['icev_compact', 'sqlite3'], pt, progress=False).summary
    plain = read_plain(bags['icev_compact', 'sqlite3'])
    half = plain['vehicle/speed'][0][len(plain['vehicle/speed'][0]) // 2]
    parts = []
    for i, sel in enumerate((lambda t: t < half, lambda t: t >= half)):
        p = tmp_path / f'part{i}'
        with bag_io.BagWriter(p) as w:
            w.write_series([(topic, bag_io.FLOAT64, t[sel(t)],
                             bag_io.encode_float64(x[sel(t)]))
                            for topic, (t, x) in plain.items()])
        parts.append(p)
    split = tmp_path / 'split'
    shutil.copytree(parts[0], split)
    shutil.copy(parts[1] / 'part1.db3', split / 'part1.db3')
    meta = yaml.safe_load((split / 'metadata.yaml').read_text())
    m1 = yaml.safe_load((parts[1] / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    info1 = m1['rosbag2_bagfile_information']
    info['relative_file_paths'] = ['part0.db3', 'part1.db3']
    info['files'] += info1['files']
    info['message_count'] += info1['message_count']
    for a, b in zip(info['topics_with_message_count'], info1['topics_with_message_count']):
        a['message_count'] += b['message_count']
    (split / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    res = evaluate_bag(split, pt, progress=False)
    close(res.summary, ref, rel=1e-12)
    for storage, mode in (('sqlite3', 'message'), ('mcap', 'file')):
        b = make_bag(tmp_path / f'z_{storage}', 'udds', 'icev_compact', storage=storage,
                     rate_hz=2.0, compression=mode)['bag']
        close(evaluate_bag(b, pt, progress=False).summary, ref, rel=1e-12)


def test_topic_map_file_and_errors(tmp_path):
    tm = bag_topics.load_topic_map(REPO / 'config' / 'topics' / 'bag_topics.yaml')
    assert {t: e.signal for t, e in tm.topics.items()} == bag_topics.DEFAULT_TOPICS
    bad = tmp_path / 'bad.yaml'
    bad.write_text('topics:\n  vehicle/speed: velocity\n')
    with pytest.raises(bag_topics.TopicMapError, match='topics.vehicle/speed.signal'):
        bag_topics.load_topic_map(bad)
    with bag_io.BagWriter(tmp_path / 'b') as w:
        w.write_float64('/odom_speed', np.arange(1, 5) * 10**9, [1.0, 2.0, 3.0, 4.0])
    r = _cli('evaluate', tmp_path / 'b', '--config', 'icev_compact', '--topics', bad)
    assert r.returncode == 2 and 'velocity' in r.stderr and 'Traceback' not in r.stderr
    good = tmp_path / 'good.yaml'
    good.write_text('max_age_s: 0.5\ntopics:\n  odom_speed: {signal: speed_mps, scale: 2.0}\n')
    r = _cli('evaluate', tmp_path / 'b', '--config', 'icev_compact', '--topics', good, '--json')
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)['distance_m'] == pytest.approx(2.0 * 7.5)


def test_battery_state_reference(tmp_path, bags):
    """A recorded BatteryState is kept as a reference (table column, report), not an input."""
    pt = pt_of('bev_compact')
    first = evaluate_bag(bags['bev_compact', 'sqlite3'], pt, progress=False,
                         out_dir=tmp_path / 'ev1', table=False, plot=False)
    # evaluate's own output bag has /battery/state: evaluating it against its speed input
    # gives the model's SoC back as the measured reference
    src = bags['bev_compact', 'sqlite3']
    merged = tmp_path / 'merged'
    with bag_io.open_bag(src) as r1, bag_io.open_bag(first.files['bag']) as r2:
        msgs = [(c.topic, c.msgtype, t, raw) for r in (r1, r2) for c, t, raw in r.messages()
                if c.topic in ('/vehicle/speed', '/vehicle/slope', '/battery/state')]
    msgs.sort(key=lambda m: m[2])
    with bag_io.BagWriter(merged) as w:
        for topic, msgtype, t, raw in msgs:
            w.write_raw(topic, msgtype, t, raw)
    res = evaluate_bag(merged, pt, progress=False, out_dir=tmp_path / 'ev2', bag_out=False,
                       plot=False)
    ref = res.report['measured_reference']
    assert ref['soc_measured_final'] == pytest.approx(first.summary['soc_final'], abs=1e-6)
    assert res.summary['soc_final'] == pytest.approx(first.summary['soc_final'], rel=1e-3)
    table = np.genfromtxt(tmp_path / 'ev2' / 'outputs.csv', delimiter=',', names=True)
    assert np.isfinite(table['soc_measured'][5:]).all()


def test_battery_state_template_encoder_equals_rosbags(tmp_path):
    """The numpy BatteryState encoder of the output bag equals rosbags' serialiser."""
    from nodes.bags.evaluate import BagSink
    sink = BagSink(tmp_path / 'b', 'sqlite3', pt_of('bev_compact'))
    enc = sink._battery_encoder()
    assert enc.ok
    rng = np.random.default_rng(2)
    n = 50
    vals = dict(sec=rng.integers(0, 2**31 - 1, n), nanosec=rng.integers(0, 10**9, n),
                voltage=rng.normal(350, 20, n), current=rng.normal(0, 50, n),
                charge=rng.uniform(0, 66, n), percentage=rng.uniform(0, 1, n),
                status=rng.integers(0, 5, n), health=rng.integers(0, 8, n))
    vals['voltage'][3] = np.nan
    fast = enc.encode(n, **vals)
    for i in range(n):
        msg = enc.make(**{k: np.asarray(v)[i].astype(enc.fields[k]).item()
                          for k, v in vals.items()})
        assert fast[i] == bytes(enc.store.serialize_cdr(msg, enc.msgtype))
    sink.close()


def test_fixed_size_batch_insert_equals_row_by_row(tmp_path):
    """One SQLite statement for fixed-size messages stores what ``executemany`` stores.

    ``executemany`` is the path of variable-size messages; ids, stamps and bytes compared.
    """
    import sqlite3
    rng = np.random.default_rng(5)
    n = 3000
    vals = rng.normal(size=n)
    vals[[3, 4]] = np.nan, -0.0
    t_ns = 1_700_000_000_123_456_789 + np.arange(n, dtype=np.int64) * 5_000_001
    datas = bag_io.encode_float64(vals)
    rows = {}
    for name, batch in (('fast', datas), ('rows', datas[:-1] + [datas[-1] + b'\0'])):
        with bag_io.BagWriter(tmp_path / name) as w:
            w.write_batch('x', bag_io.FLOAT64, t_ns, batch)
            w.write_float64('y', t_ns[:2], vals[:2])
        db = next((tmp_path / name).glob('*.db3'))
        with sqlite3.connect(db) as con:
            rows[name] = con.execute('SELECT id, topic_id, timestamp, data FROM messages '
                                     'ORDER BY id').fetchall()
    fast, slow = rows['fast'], rows['rows']
    assert [r[:3] for r in fast] == [r[:3] for r in slow]
    assert [bytes(r[3]) for r in fast[:n - 1]] == [bytes(r[3]) for r in slow[:n - 1]]
    assert [bytes(r[3]) for r in fast[:n]] == datas
    assert [r[2] for r in fast[:n]] == t_ns.tolist()
    got = bag_io.decode_float64([bytes(r[3]) for r in fast[:n]])
    np.testing.assert_array_equal(got, vals)
    with bag_io.open_bag(tmp_path / 'fast') as reader:     # rosbags reads it back
        assert sum(c.msgcount for c in reader.connections) == n + 2


def test_output_sinks_report_errors_of_their_worker_thread(tmp_path):
    """Sinks write in a thread: a bad output path fails at once, a bad chunk at close."""
    from nodes.bags.evaluate import BagSink, TableSink
    (tmp_path / 'taken').mkdir()
    with pytest.raises(bag_io.BagError):
        BagSink(tmp_path / 'taken', 'sqlite3', pt_of('icev_compact'))
    sink = TableSink(tmp_path)
    sink.add({'t_s': np.arange(3.0), 'x': np.ones(3)})
    sink.add({'x': np.ones(2)})                       # no t_s: fails in the worker
    with pytest.raises(KeyError):
        sink.close()
    table = np.genfromtxt(tmp_path / 'outputs.csv', delimiter=',', names=True)
    assert table['t_s'].tolist() == [0.0, 1.0, 2.0]   # the good chunk was written


def test_table_sink_parquet_and_csv_hold_every_chunk_exactly(tmp_path):
    """Two chunks through the threaded table sink land in both files exactly.

    Parquet equals the input bit for bit, the CSV to its 17 significant digits, with the
    columns in the first chunk's order.
    """
    pq = pytest.importorskip('pyarrow.parquet')
    from nodes.bags.evaluate import TableSink
    rng = np.random.default_rng(3)
    chunks = [{'t_s': np.arange(k, k + 40, dtype=float), 'p_w': rng.normal(0, 1e4, 40),
               'gear': rng.integers(0, 6, 40), 'flag': rng.random(40) < 0.5}
              for k in (0, 40)]
    sink = TableSink(tmp_path)
    for c in chunks:
        sink.add(c)
    files = sink.close()
    assert set(files) == {'table_csv', 'table_parquet'}
    got = pq.read_table(files['table_parquet'])
    assert got.column_names == ['t_s', 'p_w', 'gear', 'flag']
    for key in got.column_names:
        want = np.concatenate([np.asarray(c[key], dtype=float) for c in chunks])
        np.testing.assert_array_equal(got[key].to_numpy(), want)
    csv = np.genfromtxt(files['table_csv'], delimiter=',', names=True)
    np.testing.assert_array_equal(csv['p_w'], got['p_w'].to_numpy())


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_float64_columns_equal_one_topic_at_a_time(tmp_path, storage):
    """Several Float64 topics in one statement store what one topic at a time stores.

    Per topic the stamps and bytes of :meth:`BagWriter.write_float64`; rows stamp by stamp in
    the order of the topics (as the live node publishes an interval's outputs).
    """
    import sqlite3
    rng = np.random.default_rng(11)
    n, names = 2500, ['energy/wheel_power', 'energy/fuel_power', 'energy/fuel_energy']
    cols = [rng.normal(0, 1e4, n) for _ in names]
    cols[1][[0, 7]] = np.nan, -0.0
    t_ns = 1_700_000_000_000_000_123 + np.arange(n, dtype=np.int64) * 5_000_001
    for name in ('one', 'cols'):
        with bag_io.BagWriter(tmp_path / name, storage=storage) as w:
            for part in (slice(0, 1000), slice(1000, n)):        # two chunks
                if name == 'one':
                    for topic, c in zip(names, cols):
                        w.write_float64(topic, t_ns[part], c[part])
                else:
                    w.write_float64_columns(names, t_ns[part], [c[part] for c in cols])
    one, both = read_plain(tmp_path / 'one'), read_plain(tmp_path / 'cols')
    assert set(both) == set(names) == set(one)
    for topic, c in zip(names, cols):
        t_got, v_got = both[topic]
        np.testing.assert_array_equal(t_got, one[topic][0])
        np.testing.assert_array_equal(t_got, t_ns)
        np.testing.assert_array_equal(v_got, c)
    with bag_io.open_bag(tmp_path / 'cols') as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/' + t: n for t in names}
        order = [(conn.topic, t) for conn, t, _ in reader.messages()][:6]
    assert order == [('/' + names[j], int(t_ns[i])) for i in range(2) for j in range(3)]
    if storage == 'sqlite3':
        db = next((tmp_path / 'cols').glob('*.db3'))
        with sqlite3.connect(db) as con:
            raw = con.execute('SELECT data FROM messages ORDER BY id').fetchall()
        assert [bytes(r[0]) for r in raw[:3]] == [bag_io.encode_float64([c[0]])[0]
                                                  for c in cols]


def test_mcap_chunks_built_by_numpy_equal_rosbags_bytes(tmp_path):
    """The numpy MCAP path writes the bytes of rosbags' per-message ``McapWriter.write``.

    Several batches (Float64 columns of 3 topics, a 2nd type added midway, messages
    written by rosbags one by one in between) over three 1 MiB chunks: the ``.mcap`` files and
    metadata.yaml are identical to those of the same calls through rosbags message by
    message, and rosbags reads every message back.
    """
    rng = np.random.default_rng(4)
    n = 12_000
    names = ['energy/wheel_power', 'energy/fuel_power', 'energy/fuel_energy']
    cols = [rng.normal(0, 1e4, n) for _ in names]
    t_ns = 1_700_000_000_000_000_123 + np.arange(n, dtype=np.int64) * 5_000_001
    wide = [bytes(rng.integers(0, 256, 60, dtype=np.uint8)) for _ in range(n // 2)]

    def write(path, fast):
        with bag_io.BagWriter(path, storage='mcap') as w:
            if not fast:
                w._fast = lambda: None
            for part in (slice(0, 2000), slice(2000, n // 2)):
                w.write_float64_columns(names, t_ns[part], [c[part] for c in cols])
                w.write_batch('raw', bag_io.FLOAT64, t_ns[part][:3],
                              bag_io.encode_float64(cols[0][part][:3]))
            w.write_float64('single', t_ns[n // 2:n // 2 + 1], [1.5])
            for t in t_ns[n // 2:n // 2 + 3].tolist():         # rosbags' own write
                w.write_raw('alone', bag_io.FLOAT64, t, bag_io.encode_float64([t])[0])
            w.write_batch('other', 'std_msgs/msg/String', t_ns[:len(wide)], wide)
            w.write_float64_columns(names, t_ns[n // 2:], [c[n // 2:] for c in cols])

    write(tmp_path / 'fast' / 'b', True)
    write(tmp_path / 'slow' / 'b', False)
    for name in ('b.mcap', 'metadata.yaml'):
        got = (tmp_path / 'fast' / 'b' / name).read_bytes()
        assert got == (tmp_path / 'slow' / 'b' / name).read_bytes(), name
    assert (tmp_path / 'fast' / 'b' / 'b.mcap').stat().st_size > 2 * 2**20
    with bag_io.open_bag(tmp_path / 'fast' / 'b') as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        got = {}
        for conn, t, raw in reader.messages():
            got.setdefault(conn.topic, []).append((t, raw))
    assert counts['/energy/fuel_power'] == n and len(got['/energy/fuel_power']) == n
    for topic, c in zip(names, cols):
        np.testing.assert_array_equal([t for t, _ in got['/' + topic]], t_ns)
        np.testing.assert_array_equal(bag_io.decode_float64([r for _, r in got['/' + topic]]),
                                      c)


@pytest.mark.parametrize('fast', [True, False], ids=['orjson', 'pyarrow'])
def test_table_csv_bytes_equal_pyarrow_float_writer(tmp_path, monkeypatch, fast):
    """The CSV is the text of pyarrow's float64 CSV writer, through either path.

    Chunks mix integral columns (flags, zeros, values near the 2**31 limit) with -0.0, NaN,
    inf, 1e10 and fractions; the reference is ``pyarrow.csv.CSVWriter`` of the float table.
    Without orjson (pyarrow's writer, integral columns printed as int64) every byte is the
    same; with it (:mod:`nodes.common.csvtext`) every byte but the one number that pyarrow
    writes in exponent form (``1e+10``), which parses to the same double.
    """
    from nodes.common import csvtext
    if fast:
        pytest.importorskip('orjson')
    else:
        monkeypatch.setattr(csvtext, 'orjson', None)
    pa = pytest.importorskip('pyarrow')
    pcsv = pytest.importorskip('pyarrow.csv')
    from nodes.bags.evaluate import EXACT_INT_TEXT, TableSink, _arrow_table
    rng = np.random.default_rng(8)
    n = 500
    edge = np.array([EXACT_INT_TEXT - 1, -(EXACT_INT_TEXT - 1), 1e9, 99999.0, 0.0])
    chunks = []
    for k in range(4):
        c = {'t_s': np.arange(k * n, (k + 1) * n) * 0.005,
             'gear': rng.integers(0, 6, n).astype(float),
             'zero': np.zeros(n),
             'edge': np.resize(edge, n),
             'power_w': rng.normal(0, 1e4, n)}
        c['odd'] = rng.integers(-5, 5, n).astype(float)
        c['odd'][k] = (-0.0, np.nan, np.inf, 1e10)[k]           # each breaks the int path
        if k == 2:
            c['edge'][7] = EXACT_INT_TEXT
        chunks.append(c)
    sink = TableSink(tmp_path)
    for c in chunks:
        sink.add(c)
    sink.close()
    ref = tmp_path / 'ref.csv'
    names = list(chunks[0])
    schema = _arrow_table(pa, names, [chunks[0][k] for k in names]).schema
    with pcsv.CSVWriter(str(ref), schema) as w:
        for c in chunks:
            w.write_table(_arrow_table(pa, names, [c[k] for k in names]))
    got = (tmp_path / 'outputs.csv').read_bytes()
    want = ref.read_bytes()
    if fast:
        assert want.count(b'e+10') == 1 and b'e+' not in got
        assert got == want.replace(b'1e+10', b'10000000000')
    else:
        assert got == want
    assert b',-0\n' in got
    from nodes.bags.evaluate import _integer_columns
    arrays = [chunks[2][k] for k in names]
    types = dict(zip(names, _integer_columns(pa, _arrow_table(pa, names, arrays),
                                             arrays).schema.types))
    assert types['gear'] == types['zero'] == pa.int64()       # the integer path is taken
    assert types['edge'] == types['odd'] == types['power_w'] == pa.float64()
    table = np.genfromtxt(tmp_path / 'outputs.csv', delimiter=',', names=True)
    np.testing.assert_array_equal(table['gear'], np.concatenate([c['gear'] for c in chunks]))
