"""``vehicle-energy fleet``: discovery, vehicle mapping, and real Dask runs with faults.

A mixed source tree (sqlite3 and mcap bags made by make-bag, a CAN log in ASC and one in
python-can CSV, a FIT and a CSV ride, a cycle CSV) plus corrupt, empty and truncated files
is run on a LocalCluster and on a real ``dask scheduler`` with two ``dask worker`` processes
on loopback, one of which is killed mid-run. Every good file must have exactly one row equal
to what the single-file command prints with ``--json``; every bad file one error row.
"""
import json
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip('distributed')
pytest.importorskip('pyarrow')
pytest.importorskip('rosbags')
can = pytest.importorskip('can')

from nodes.bags.synth import make_bag  # noqa: E402
from nodes.cli.main import main  # noqa: E402
from nodes.fleet import dataset as ds  # noqa: E402
from nodes.fleet.sources import csv_kind, discover  # noqa: E402
from nodes.fleet.tasks import DELAY_ENV, FileTimeLimit, run_task, time_limit  # noqa: E402
from nodes.fleet.vehicles import config_hash, load_vehicles, VehiclesError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
GOOD = ('van-a/trip1', 'van-a/trip2.mcap', 'van-a/cycle.csv', 'van-b/drive.asc',
        'van-b/drive_can.csv', 'bike/ride.fit', 'bike/ride.csv')
BAD = ('van-a/corrupt', 'van-a/empty.mcap', 'van-a/truncated.db3', 'van-b/garbage.asc',
       'van-a/empty.csv')
VEHICLES = """\
vehicles:
  van-a: {config: bev_compact, paths: ['*/van-a/*']}
  van-b: {config: hev_parallel, can_map: ev_example_map, paths: ['*/van-b/*']}
  bike: {config: bicycle, paths: ['*/bike/*']}
"""


def _cycle_csv(path, n=90, top=15.0):
    t = np.arange(n, dtype=float)
    v = top * np.sin(np.pi * t / (n - 1)) ** 2
    np.savetxt(path, np.column_stack([t, v]), delimiter=',', header='time_s,speed_mps',
               comments='', fmt='%.9g')
    return path


def _can_log(path, seconds=10.0):
    from nodes.can.dbc import load_dbc
    from nodes.can.synth import ev_drive
    db = load_dbc(REPO / 'config' / 'can' / 'ev_example.dbc')
    with can.Logger(str(path)) as w:
        for m in ev_drive(db, duration_s=seconds).messages():
            w.on_message_received(m)
    return path


def _tree(root):
    """The mixed source tree; returns (root, VEHICLES.yaml)."""
    from nodes.rides.readers import write_fit
    a, b, k = root / 'van-a', root / 'van-b', root / 'bike'
    for d in (a, b, k):
        d.mkdir(parents=True)
    cyc = _cycle_csv(root / 'cyc.csv')
    make_bag(a / 'trip1', str(cyc), 'bev_compact')
    make_bag(root / 'tmp_mcap', str(cyc), 'bev_compact', storage='mcap')
    shutil.move(str(next((root / 'tmp_mcap').glob('*.mcap'))), a / 'trip2.mcap')
    shutil.rmtree(root / 'tmp_mcap')
    cyc.rename(a / 'cycle.csv')
    _can_log(b / 'drive.asc')
    _can_log(b / 'drive_can.csv')
    t = np.arange(0.0, 120.0)
    v = 6.0 + 2.0 * np.sin(t / 15.0)
    write_fit(k / 'ride.fit', t, speed_mps=v, power_w=150 + 20 * np.sin(t / 7.0))
    np.savetxt(k / 'ride.csv', np.column_stack([t, v, 160 + 0 * t]), delimiter=',',
               header='t_s,speed_mps,power_w', comments='', fmt='%.6g')
    # damaged inputs
    (a / 'corrupt').mkdir()
    (a / 'corrupt' / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, bag\n')
    (a / 'empty.mcap').write_bytes(b'')
    db3 = next((a / 'trip1').glob('*.db3')).read_bytes()
    # cut inside its first page: nothing left to salvage (a longer cut is read up to the
    # cut, test_bag_damaged.py), so the source stays an error row
    (a / 'truncated.db3').write_bytes(db3[:2048])
    (b / 'garbage.asc').write_text('this is not\x00 a CAN log\n' * 5)
    (a / 'empty.csv').write_text('')
    (root / 'notes.txt').write_text('not a source')
    vehicles = root / 'vehicles.yaml'
    vehicles.write_text(VEHICLES)
    return root, vehicles


@pytest.fixture(scope='module')
def tree(tmp_path_factory):
    return _tree(tmp_path_factory.mktemp('fleet') / 'src')


def _single(rel, root, capsys):
    """The ``--json`` of the single-file command for a good source."""
    p = str(root / rel)
    if rel.startswith('van-a/cycle'):
        argv = ['simulate', '--config', 'bev_compact', '--cycle', p, '--json']
    elif rel.startswith('van-a'):
        argv = ['evaluate', p, '--config', 'bev_compact', '--json', '--no-bag', '--no-plot']
    elif rel.startswith('van-b'):
        argv = ['can', 'evaluate', p, '--map', 'ev_example_map', '--config', 'hev_parallel',
                '--json']
    else:
        argv = ['ride', p, '--config', 'bicycle', '--json']
    capsys.readouterr()
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def _rows(dataset, root):
    return {os.path.relpath(r['source'], root): r for r in ds.read_summary(dataset).to_pylist()}


def _check_dataset(dataset, root, capsys, bad=BAD):
    files = sorted(p.name for p in (Path(dataset) / 'summary').iterdir())
    assert not [f for f in files if f.startswith('.')], 'temporary files left behind'
    rows = _rows(dataset, root)
    assert len(files) == len(rows) == len(GOOD) + len(bad)
    assert sorted(rows) == sorted(GOOD + bad)
    for rel in bad:
        assert rows[rel]['status'] == 'error' and rows[rel]['error'], rel
        assert rows[rel]['distance_m'] is None
    for rel in GOOD:
        r = rows[rel]
        assert r['status'] == 'ok', (rel, r['error'])
        ref = _single(rel, root, capsys)
        doc = json.loads(r['summary_json'])
        for k in ds.SUMMARY_KEYS:
            if ref[k] is None:
                assert r[k] is None, (rel, k)
            else:
                assert r[k] == pytest.approx(ref[k], rel=1e-12, abs=1e-12), (rel, k)
        ref.pop('bag_report', None), doc.pop('bag_report', None)
        assert doc == ref, rel
    return rows


def test_discovery_kinds_and_csv_header(tree):
    root, _ = tree
    sources, problems = discover([root, root / 'van-a' / '*.mcap', root / 'missing'])
    kinds = {Path(s.url).relative_to(root).as_posix(): s.kind for s in sources}
    assert kinds == {
        'van-a/trip1': 'bag', 'van-a/trip2.mcap': 'bag', 'van-a/cycle.csv': 'csv',
        'van-b/drive.asc': 'can', 'van-b/drive_can.csv': 'can', 'bike/ride.fit': 'ride',
        'bike/ride.csv': 'csv', 'van-a/corrupt': 'bag', 'van-a/empty.mcap': 'bag',
        'van-a/truncated.db3': 'bag', 'van-b/garbage.asc': 'can', 'van-a/empty.csv': 'csv'}
    assert len(sources) == len(kinds)                  # the glob found nothing new
    assert problems == [f'{root / "missing"}: no such file or directory']
    url, _ = discover([f'file://{root}/van-a/*.mcap'])      # fsspec URL of the local disk
    assert [s.url for s in url] == [str(root / 'van-a' / 'empty.mcap'),
                                    str(root / 'van-a' / 'trip2.mcap')]
    assert csv_kind('timestamp,arbitration_id,extended,remote,error,dlc,data') == 'can'
    assert csv_kind('time_s,speed_mps') == 'csv'


def test_vehicle_mapping_rules(tmp_path, tree):
    root, vehicles = tree
    vmap = load_vehicles(vehicles)
    assert vmap.assign(str(root / 'van-b' / 'drive.asc')).can_map == 'ev_example_map'
    with pytest.raises(VehiclesError, match='no vehicle'):
        vmap.assign(str(root / 'elsewhere' / 'x.mcap'))
    manifest = tmp_path / 'm.csv'
    manifest.write_text('path,vehicle_id\nsrc/x.mcap,truck-9\n')
    doc = tmp_path / 'v.yaml'
    doc.write_text('manifest: m.csv\nmetadata_key: vehicle_id\n'
                   'default: {config: icev_compact, id: "{parent}"}\n'
                   'vehicles:\n  truck-9: {config: hev_series}\n')
    vmap = load_vehicles(doc)
    a = vmap.assign(str(tmp_path / 'src' / 'x.mcap'))
    assert (a.vehicle_id, a.config) == ('truck-9', 'hev_series')
    a = vmap.assign(str(tmp_path / 'v7' / 'y'), {'custom_data': {'vehicle_id': 'truck-9'}})
    assert a.vehicle_id == 'truck-9'
    a = vmap.assign(str(tmp_path / 'v7' / 'y.mcap'))
    assert (a.vehicle_id, a.config) == ('v7', 'icev_compact')
    h0 = config_hash(a, 'bag')
    over = load_vehicles(doc, overrides=['battery.soc_init=0.7'])
    h1 = config_hash(over.assign(str(tmp_path / 'v7' / 'y.mcap')), 'bag')
    assert h0 != h1 and h0 == config_hash(a, 'bag')
    doc.write_text('vehicles: {a: {config: x, colour: red}}\n')
    with pytest.raises(VehiclesError, match='unknown keys'):
        load_vehicles(doc)


def test_time_limit_gives_an_error_row(tree, tmp_path, monkeypatch):
    from nodes.fleet.runner import plan
    root, _ = tree
    monkeypatch.setenv(DELAY_ENV, 'cycle.csv=30')
    sources, _ = discover([root / 'van-a' / 'cycle.csv'])
    options = dict(samples=False, chunk_messages=1000, time_limit_s=0.3)
    tasks, _ = plan(sources, load_vehicles(config='bev_compact'), options, 'v')
    t0 = time.perf_counter()
    row = run_task(tasks[0], tmp_path / 'ds')
    assert time.perf_counter() - t0 < 10
    assert row['status'] == 'error' and row['error'] == 'time limit of 0.3 s per file exceeded'
    assert ds.read_summary(tmp_path / 'ds').column('error').to_pylist() == [row['error']]
    monkeypatch.delenv(DELAY_ENV)
    row = run_task(tasks[0], tmp_path / 'ds')              # same file, no delay: a good row
    assert row['status'] == 'ok' and row['distance_m'] > 0
    assert ds.read_summary(tmp_path / 'ds').num_rows == 1


def test_time_limit_interrupts_python_code():
    t0 = time.perf_counter()
    with pytest.raises(FileTimeLimit):
        with time_limit(0.2):
            while True:
                sum(range(1000))
    assert time.perf_counter() - t0 < 5.0
    with time_limit(5.0):                      # a limit not reached changes nothing
        x = sum(range(10))
    assert x == 45


def test_local_cluster_mixed_run_and_resume(tree, tmp_path, capsys):
    root, vehicles = tree
    out = tmp_path / 'ds'
    rc = main(['fleet', 'run', str(root), '--vehicles', str(vehicles), '--out', str(out),
               '--workers', '2', '--samples', '--quiet', '--no-dashboard'])
    text = capsys.readouterr().out
    assert rc == 1, text                               # error rows present
    assert 'van-a' in text and 'error:' in text
    rows = _check_dataset(out, root, capsys)
    assert rows['van-b/drive_can.csv']['kind'] == 'can'
    assert rows['van-a/cycle.csv']['kind'] == 'cycle'
    assert rows['bike/ride.csv']['kind'] == 'ride'
    # per-sample tables, partitioned by vehicle and date, hold the row's intervals
    import pyarrow.dataset as pads
    trip = rows['van-a/trip1']
    assert trip['samples_path'].startswith('samples/vehicle_id=van-a/date=1970-01-01/')
    smp = pads.dataset(str(out / 'samples'), partitioning='hive').to_table(
        filter=pads.field('source_key') == trip['source_key'])
    assert smp.num_rows == json.loads(trip['summary_json'])['bag_report']['intervals'] > 50
    e = float(np.sum(smp.column('wheel_power_w').to_numpy() * smp.column('dt_s').to_numpy()))
    assert e == pytest.approx(trip['wheel_energy_j'], rel=1e-9)
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / 'summary').iterdir()}
    # resume: nothing to do, nothing rewritten
    rc = main(['fleet', 'run', str(root), '--vehicles', str(vehicles), '--out', str(out),
               '--resume', '--json'])
    res = json.loads(capsys.readouterr().out)
    assert res['skipped'] == len(GOOD) + len(BAD) and res['submitted'] == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / 'summary').iterdir()} == mtimes
    # a report of the dataset
    assert main(['fleet', 'report', str(out), '--json']) == 0
    rep = json.loads(capsys.readouterr().out)
    van_a = next(v for v in rep['vehicles'] if v['vehicle_id'] == 'van-a')
    assert van_a['ok'] == 3 and van_a['errors'] == 4
    ok = [r for r in rows.values() if r['vehicle_id'] == 'van-a' and r['status'] == 'ok']
    e_kwh = sum(r['battery_energy_j'] for r in ok) / 3.6e6
    assert van_a['energy_kwh'] == pytest.approx(e_kwh, rel=1e-12)
    assert van_a['kwh_per_100km'] == pytest.approx(
        100 * e_kwh / (sum(r['distance_m'] for r in ok) / 1e3), rel=1e-12)
    assert Path(rep['files']['plot_distribution']).stat().st_size > 1000


def _env(**extra):
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND='Agg', **extra)
    return env


def _wait_rows(dataset, n, proc, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        d = Path(dataset) / 'summary'
        if d.is_dir() and len([p for p in d.iterdir() if not p.name.startswith('.')]) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f'fewer than {n} rows after {timeout} s')


def _scheduler(tmp_path):
    sfile = tmp_path / 'scheduler.json'
    sched = subprocess.Popen([PY, '-m', 'distributed.cli.dask_scheduler', '--host', '127.0.0.1',
                              '--port', '0', '--no-dashboard', '--scheduler-file', str(sfile)],
                             env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.monotonic() + 30
    while not sfile.exists() or not sfile.read_text().strip():
        assert time.monotonic() < end and sched.poll() is None, 'scheduler did not start'
        time.sleep(0.05)
    time.sleep(0.1)
    return sched, sfile, json.loads(sfile.read_text())['address']


def test_real_scheduler_two_workers_one_killed(tree, tmp_path, capsys):
    root, vehicles = tree
    bags = tmp_path / 'bags'
    bags.mkdir()
    for i in range(6):
        shutil.copytree(root / 'van-a' / 'trip1', bags / f'trip{i:02d}')
    shutil.copy(root / 'van-a' / 'truncated.db3', bags / 'truncated.db3')
    sched, sfile, address = _scheduler(tmp_path)
    workers = []
    try:
        for name in ('w1', 'w2'):
            workers.append(subprocess.Popen(
                [PY, '-m', 'distributed.cli.dask_worker', '--scheduler-file', str(sfile),
                 '--nthreads', '1', '--no-nanny', '--no-dashboard', '--host', '127.0.0.1',
                 '--name', name], env=_env(**{DELAY_ENV: 'trip*=0.5'}),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / 'ds'
        cli = subprocess.Popen([PY, '-m', 'nodes.cli', 'fleet', 'run', str(bags), '--config',
                                'bev_compact', '--out', str(out), '--scheduler', address,
                                '--json'], env=_env(), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        _wait_rows(out, 2, cli)
        workers[0].send_signal(signal.SIGKILL)        # a worker dies with a task running
        workers[0].wait(10)
        stdout, stderr = cli.communicate(timeout=90)
        assert cli.returncode == 1, stderr            # one error row (the truncated bag)
        res = json.loads(stdout)
        assert res['ok'] == 6 and res['error'] == 1 and res['lost'] == 0
        rows = ds.read_summary(out).to_pylist()
        assert len(rows) == 7 and len({r['source'] for r in rows}) == 7
        ref = _single('van-a/trip1', root, capsys)
        for r in rows:
            if r['source'].endswith('truncated.db3'):
                assert r['status'] == 'error' and 'cannot read bag' in r['error']
                continue
            assert r['status'] == 'ok'
            for k in ds.SUMMARY_KEYS:
                assert r[k] == (None if ref[k] is None else pytest.approx(ref[k], rel=1e-12))
        pids = {r['worker'].rsplit(':', 1)[1] for r in rows}
        assert str(workers[1].pid) in pids             # the survivor took the rest
    finally:
        for p in workers + [sched]:
            if p.poll() is None:
                p.terminate()
        for p in workers + [sched]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_interrupted_run_then_resume(tree, tmp_path):
    root, _ = tree
    bags = tmp_path / 'bags'
    bags.mkdir()
    for i in range(6):
        shutil.copytree(root / 'van-a' / 'trip1', bags / f'trip{i:02d}')
    out = tmp_path / 'ds'
    args = [PY, '-m', 'nodes.cli', 'fleet', 'run', str(bags), '--config', 'bev_compact',
            '--out', str(out), '--workers', '1', '--no-dashboard']
    cli = subprocess.Popen(args, env=_env(**{DELAY_ENV: 'trip*=0.8'}), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    _wait_rows(out, 2, cli)
    cli.send_signal(signal.SIGINT)                     # Ctrl-C
    stdout, stderr = cli.communicate(timeout=60)
    assert cli.returncode == 130, stderr
    assert '--resume' in stderr and 'Traceback' not in stderr
    first = {p.name: p.stat().st_mtime_ns for p in (out / 'summary').iterdir()}
    assert 2 <= len(first) < 6
    done = subprocess.run(args + ['--resume', '--json'], env=_env(), capture_output=True,
                          text=True, timeout=90)
    assert done.returncode == 0, done.stderr
    res = json.loads(done.stdout)
    assert res['skipped'] == len(first) and res['ok'] == 6 - len(first)
    after = {p.name: p.stat().st_mtime_ns for p in (out / 'summary').iterdir()}
    assert len(after) == 6 and all(after[k] == v for k, v in first.items())
    assert all(r['status'] == 'ok' for r in ds.read_summary(out).to_pylist())


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(['fleet', 'run', str(tmp_path), '--out', str(tmp_path / 'o')]) == 2
    assert 'give --vehicles' in capsys.readouterr().err
    assert main(['fleet', 'run', str(tmp_path / 'none'), '--config', 'bev_compact',
                 '--out', str(tmp_path / 'o')]) == 2
    assert 'no source found' in capsys.readouterr().err
    (tmp_path / 'mine').mkdir()
    (tmp_path / 'mine' / 'precious.txt').write_text('x')
    _cycle_csv(tmp_path / 'c.csv')
    assert main(['fleet', 'run', str(tmp_path / 'c.csv'), '--config', 'bev_compact',
                 '--out', str(tmp_path / 'mine')]) == 2
    assert 'not a fleet dataset' in capsys.readouterr().err
    assert main(['fleet', 'report', str(tmp_path / 'mine')]) == 2
    assert (tmp_path / 'mine' / 'precious.txt').read_text() == 'x'


def test_cli_starts_without_importing_dask():
    code = ('import sys; from nodes.cli.main import build_parser; build_parser(); '
            'print(any(m.startswith(("dask", "distributed")) for m in sys.modules))')
    out = subprocess.run([PY, '-c', code], env=_env(), capture_output=True, text=True)
    assert out.stdout.strip() == 'False', out.stderr


def test_demo_ends_with_a_fleet_run(tmp_path, capsys):
    from nodes.cli.demo import run_fleet
    assert run_fleet(tmp_path, workers=1) == 0
    text = capsys.readouterr().out
    rows = ds.read_summary(tmp_path / 'fleet' / 'dataset').to_pylist()
    assert len(rows) == 9 and all(r['status'] == 'ok' for r in rows)
    assert sorted({r['vehicle_id'] for r in rows}) == ['van-ev', 'van-hev', 'van-ice']
    assert len({r['start_time'].date() for r in rows}) == 3        # one trip a day
    assert 'van-ice' in text and (tmp_path / 'fleet' / 'report' / 'trend.png').is_file()


def test_a_file_that_kills_its_workers_gets_an_error_row(tree, tmp_path):
    from distributed import KilledWorker
    from nodes.fleet.runner import _failed, plan
    root, _ = tree
    sources, _ = discover([root / 'van-a' / 'cycle.csv'])
    tasks, _ = plan(sources, load_vehicles(config='bev_compact'), {}, 'v')
    result = dict(lost=0)
    row = _failed(tasks[0], KilledWorker('fleet-x', 'tcp://127.0.0.1:1', 3), tmp_path, result)
    assert row['status'] == 'error' and row['error'].startswith('KilledWorker: ')
    assert ds.read_summary(tmp_path).column('source').to_pylist() == [tasks[0]['url']]
    assert result['lost'] == 0


def test_vehicle_from_bag_metadata(tree, tmp_path):
    from nodes.fleet.runner import plan
    from nodes.fleet.sources import bag_metadata
    root, _ = tree
    bag = tmp_path / 'unsorted' / 'rec_0001'
    shutil.copytree(root / 'van-a' / 'trip1', bag)
    meta = bag / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('custom_data: null',
                                             'custom_data: {vehicle_id: truck-3}'))
    assert bag_metadata(str(bag)) == {'custom_data': {'vehicle_id': 'truck-3'},
                                      'start_time_ns': 10_000_000_000}
    doc = tmp_path / 'v.yaml'
    doc.write_text('metadata_key: vehicle_id\ndefault: {config: bev_compact}\n'
                   'vehicles:\n  truck-3: {config: icev_compact}\n')
    sources, _ = discover([tmp_path / 'unsorted'])
    tasks, _ = plan(sources, load_vehicles(doc), {}, 'v')
    assert (tasks[0]['vehicle_id'], tasks[0]['config']) == ('truck-3', 'icev_compact')
    doc.write_text('default: {config: bev_compact}\n')       # metadata not asked for
    tasks, _ = plan(sources, load_vehicles(doc), {}, 'v')
    assert tasks[0]['vehicle_id'] == 'unsorted'


def test_report_statistics_on_a_written_dataset(tmp_path):
    """Hand-made rows: weighted energy per 100 km, trend slope, one robust-z outlier."""
    from nodes.fleet.report import build_report, robust_z
    day = 86400.0
    t0 = 1_780_000_000.0
    # van-1: 10 km trips at 15 + 0.1 * k kWh/100km (trend 3 kWh/100km per 30 days),
    # trip 7 at 40 kWh/100km; van-2: 20 km trips at 20 kWh/100km; one error row
    rows = []
    for k in range(10):
        e100 = 40.0 if k == 7 else 15.0 + 0.1 * k
        rows.append(('van-1', 10e3, e100, t0 + k * day))
    for k in range(3):
        rows.append(('van-2', 20e3, 20.0, t0 + k * day))
    for i, (v, d, e100, t) in enumerate(rows):
        kwh = e100 * d / 1e5
        ds.write_row(tmp_path, ds.make_row(
            source=f'/f/{i}', source_key=f'{i:020x}', vehicle_id=v, status='ok',
            start_time=t, summary=dict(distance_m=d, battery_energy_j=kwh * 3.6e6,
                                       duration_s=600.0)))
    ds.write_row(tmp_path, ds.make_row(source='/f/bad', source_key='f' * 20,
                                       vehicle_id='van-2', status='error', error='x'))
    rep = build_report(tmp_path, z_limit=3.5)
    v1 = next(v for v in rep.vehicles if v['vehicle_id'] == 'van-1')
    v2 = next(v for v in rep.vehicles if v['vehicle_id'] == 'van-2')
    e = [r[2] for r in rows[:10]]
    assert v1['kwh_per_100km'] == pytest.approx(np.mean(e), rel=1e-12)   # equal distances
    assert v1['median_kwh_per_100km'] == pytest.approx(np.median(e), rel=1e-12)
    assert (v2['files'], v2['ok'], v2['errors']) == (4, 3, 1)
    assert v2['kwh_per_100km'] == pytest.approx(20.0, rel=1e-12)
    assert rep.fleet['kwh_per_100km'] == pytest.approx(
        (sum(e) * 10 + 3 * 20.0 * 20) / (100 + 60), rel=1e-12)       # distance-weighted
    assert [o['source'] for o in rep.outliers] == ['/f/7']
    med = np.median(e)
    mad = np.median(np.abs(np.array(e) - med))
    assert rep.outliers[0]['robust_z'] == pytest.approx(0.6745 * (40.0 - med) / mad)
    assert np.isnan(robust_z([1.0, 1.0, 1.0, 5.0])).all()          # MAD 0: no z
    slope = np.polyfit(np.arange(10.0) * day, e, 1)[0] * 30 * day
    assert v1['trend_kwh_per_100km_per_30d'] == pytest.approx(slope, rel=1e-9)
    assert {(t['vehicle_id'], t['period']) for t in rep.trend} >= {('van-1', '2026-05-28')}
    assert [e['source'] for e in rep.errors] == ['/f/bad']


def test_parsed_vehicle_files_are_cached_by_content(tmp_path):
    from nodes.common.config import read_parameters
    p = tmp_path / 'v.yaml'
    p.write_text('/**:\n  ros__parameters:\n    vehicle: {mass_kg: 1000.0}\n')
    first = read_parameters(p)
    first['vehicle.mass_kg'] = -1.0                          # callers get their own copy
    assert read_parameters(p) == {'vehicle.mass_kg': 1000.0}
    p.write_text('/**:\n  ros__parameters:\n    vehicle: {mass_kg: 2000.0}\n')   # same size
    assert read_parameters(p) == {'vehicle.mass_kg': 2000.0}
