"""CAN benchmarks: vectorised decoding vs a cantools loop, log reading, bridge latency.

Decoding is compared on the same frames in the same run; latency is frame -> topic.

* decode: ``nodes.can.decode.Decoder.decode`` (ID/PGN matching, counting, numpy bit
  extraction, J1939 masking) against ``db.decode_message(id, data, decode_choices=False)``
  called per frame, on the same random frames (example EV DBC: Intel/Motorola, signed,
  multiplexed, float signals, 5 % unknown IDs; J1939 DBC). Best of 3 runs each, pinned to
  one CPU (numbers per core).
* logs: end to end, log file -> decoded signals, per format (candump, ASC, TRC, CSV, BLF, MF4):
  ``nodes.can.offline.decode_log`` (the vectorised readers + decoder) against python-can's
  ``LogReader`` + ``db.decode_message`` per frame, on the same file written by python-can's
  writer, best of 3 each; the ``can decode`` CLI as a process (start included) once; the
  1-minute load average before and after each format.
* e2e: end to end as processes, process start to exit: ``vehicle-energy can decode LOG --dbc
  DBC --json`` (``python -m nodes.cli``, compiled-DBC cache warm in a private
  ``XDG_CACHE_HOME``; the cold first run, which parses the DBC with cantools, is reported
  apart) against a peer process that imports python-can and cantools, loads the DBC and runs
  ``can.LogReader`` + ``db.decode_message`` per frame; same file (python-can's writer, 850 000
  frames per format, MF4 200 000), alternated, repeated, best and median wall time, both
  pinned to the same CPU; ``uptime`` load before and after each format. Also ``--out`` CSV
  and Parquet on the candump log (section ``outputs``).
* latency: the bridge on a python-can ``virtual`` bus in a child process, whose main thread
  sends vehicle-speed frames (value = sequence number) among unmapped load frames at a total
  rate; a probe node in this process receives ``vehicle/speed``; latency = receive time -
  send time (``time.monotonic_ns``, CLOCK_MONOTONIC in both processes), lost samples counted.
  The sender shares the bridge's interpreter (a real bus would not), so this is an upper
  bound of the bridge's own latency.

    python bench/bench_can.py [--quick] [--frames 1000000] [--sections decode,logs,latency]

Prints a markdown table, writes JSON to ``bench/results/can.json`` (``can_quick.json``).
"""
import argparse
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(80 + os.getpid() % 10))
CAN_DIR = REPO / 'config' / 'can'


def machine():
    """CPU model (lscpu), core count, Python and library versions."""
    import can
    import cantools
    from machine_info import machine as info
    return info(cantools=cantools.__version__, python_can=can.__version__)


def best_of(fn, repeat=3):
    """Fastest wall time of ``fn()`` over ``repeat`` runs [s] and its last result."""
    best, result = float('inf'), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def bench_decode(dbc_name, n, unknown, repeat):
    """Vectorised vs cantools loop on the same ``n`` random frames of one DBC."""
    from nodes.can import synth
    from nodes.can.dbc import load_dbc
    from nodes.can.decode import Decoder
    db = load_dbc(CAN_DIR / dbc_name)
    frames = synth.random_frames(db, n, seed=1, unknown=unknown)
    lengths = {m.frame_id: m.length for m in db.messages}
    rows = [(fid, bytes(row[:lengths.get(fid, 8)]))
            for fid, row in zip(frames.arbitration_id.tolist(), frames.data)]

    def vectorised():
        decoder = Decoder(db)
        decoder.decode(frames)
        return decoder.counts

    def loop():
        decoded = 0
        decode = db.decode_message
        for fid, data in rows:
            try:
                decode(fid, data, decode_choices=False)
                decoded += 1
            except (KeyError, Exception):  # noqa: BLE001 - unknown IDs, bad mux values
                pass
        return decoded

    t_vec, counts = best_of(vectorised, repeat)
    t_loop, decoded = best_of(loop, repeat)
    return {'dbc': dbc_name, 'frames': n, 'decoded_vectorised': counts.decoded_frames,
            'decoded_cantools': decoded, 'vectorised_s': t_vec, 'cantools_s': t_loop,
            'vectorised_fps': n / t_vec, 'cantools_fps': n / t_loop,
            'speedup': t_loop / t_vec}


def best_of_cpu(fn, repeat=3):
    """Fastest wall time and fastest process CPU time of ``fn()`` [s], and its last result.

    CPU time counts this process only, so on a loaded machine it is closer to the figure of
    an idle core than the wall time (both are reported).
    """
    wall, cpu, result = float('inf'), float('inf'), None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu, result


def load_average():
    """The 1-minute load average (``os.getloadavg``), as ``uptime`` prints it."""
    return round(os.getloadavg()[0], 2)


def write_log(path, frames):
    """Write frames with python-can's writer for the suffix of ``path``."""
    import can
    with can.Logger(str(path)) as writer:
        for t, fid, ext, n, row in zip(frames.timestamp.tolist(),
                                       frames.arbitration_id.tolist(),
                                       frames.is_extended.tolist(), frames.dlc.tolist(),
                                       frames.data):
            writer.on_message_received(can.Message(
                timestamp=t, arbitration_id=fid, is_extended_id=ext, data=bytes(row[:n]),
                channel=0))


def python_can_loop(path, db):
    """The peer: python-can's LogReader, cantools ``decode_message`` per frame."""
    import can
    decoded = 0
    decode = db.decode_message
    for msg in can.LogReader(str(path)):
        try:
            decode(msg.arbitration_id, msg.data, decode_choices=False)
            decoded += 1
        except (KeyError, Exception):  # noqa: BLE001 - unknown IDs, short frames
            pass
    return decoded


#: python-can's MF4 writer and reader take minutes per million frames: MF4 uses fewer.
MF4_FRAMES = 200_000


def bench_logs(n, formats, repeat, tmp):
    """End to end (read + decode to signals) per format vs the python-can + cantools loop.

    Both run on the same file written by python-can's writer: ``n`` random frames of the
    example EV DBC (5 % unknown IDs; MF4 at most :data:`MF4_FRAMES`). *Ours* is
    ``nodes.can.offline.decode_log`` (the ``can decode`` path without the process start);
    *CLI* is ``vehicle-energy can decode LOG --dbc ev_example --json`` as a process, start
    included, run once.
    """
    from nodes.can import synth
    from nodes.can.dbc import load_dbc
    from nodes.can.logreport import LogReport
    from nodes.can.offline import decode_log
    db = load_dbc(CAN_DIR / 'ev_example.dbc')
    frames = synth.random_frames(db, n, seed=2, unknown=0.05)
    out = []
    for suffix in formats:
        path = Path(tmp) / f'bench{suffix}'
        n = len(frames) if suffix != '.mf4' else min(len(frames), MF4_FRAMES)
        write_log(path, frames if n == len(frames) else frames.take(slice(0, n)))
        load0 = load_average()
        report = LogReport()

        def ours():
            result = decode_log(path, db)
            report.__dict__.update(result.log.__dict__)
            return result.counts.decoded_frames

        t_ours, c_ours, decoded = best_of_cpu(ours, repeat)
        t_peer, c_peer, decoded_peer = best_of_cpu(lambda: python_can_loop(path, db), repeat)
        env = dict(os.environ, PYTHONPATH=str(REPO))
        t0 = time.perf_counter()
        cli = subprocess.run([sys.executable, '-m', 'nodes.cli', 'can', 'decode', str(path),
                              '--dbc', 'ev_example', '--json'], env=env, cwd=REPO,
                             capture_output=True, text=True)
        t_cli = time.perf_counter() - t0
        out.append({'format': suffix, 'frames': n, 'bytes': path.stat().st_size,
                    'decoded': decoded, 'decoded_peer': decoded_peer,
                    'per_line_frames': report.per_line, 'ours_s': t_ours, 'peer_s': t_peer,
                    'cli_s': t_cli if cli.returncode == 0 else None,
                    'ours_fps': n / t_ours, 'peer_fps': n / t_peer,
                    'ours_cpu_s': c_ours, 'peer_cpu_s': c_peer,
                    'ours_cpu_fps': n / c_ours, 'peer_cpu_fps': n / c_peer,
                    'speedup_cpu': c_peer / c_ours,
                    'cli_fps': n / t_cli if cli.returncode == 0 else None,
                    'speedup': t_peer / t_ours, 'load_before': load0,
                    'load_after': load_average()})
        print(f"  {suffix}: ours {n / t_ours / 1e6:.2f} M/s, peer {n / t_peer / 1e6:.3f} M/s, "
              f"x{t_peer / t_ours:.1f}; CPU {n / c_ours / 1e6:.2f} vs {n / c_peer / 1e6:.3f} "
              f"M/s; CLI {n / t_cli / 1e6:.2f} M/s, load {load0}", file=sys.stderr)
        path.unlink()
    return out


def peer_process(path, dbc):
    """The end-to-end peer (a process of its own): python-can + cantools, print decoded count."""
    import can
    import cantools
    db = cantools.database.load_file(dbc, strict=False)
    decoded = 0
    decode = db.decode_message
    for msg in can.LogReader(path):
        try:
            decode(msg.arbitration_id, msg.data, decode_choices=False)
            decoded += 1
        except (KeyError, Exception):  # noqa: BLE001 - unknown IDs, short frames
            pass
    print(decoded)
    return 0


def _process_env(tmp):
    """Environment of the measured processes: this tree, a private DBC cache, bytecode kept.

    An installed package has its modules compiled (pip and colcon write ``__pycache__``),
    as python-can and cantools in site-packages have; with ``PYTHONDONTWRITEBYTECODE`` set,
    every run of this tree would compile its modules again (about 0.1 s). The bytecode goes
    to a private ``PYTHONPYCACHEPREFIX`` (written by the cold first run), not into the tree.
    """
    env = dict(os.environ, PYTHONPATH=str(REPO), XDG_CACHE_HOME=str(Path(tmp) / 'cache'),
               PYTHONPYCACHEPREFIX=str(Path(tmp) / 'pycache'))
    env.pop('PYTHONDONTWRITEBYTECODE', None)
    return env


def _timed(cmd, env, cpu):
    """Run ``cmd`` pinned to ``cpu`` (an int, or a set of CPUs): (wall s, CPU s, stdout)."""
    cpus = {cpu} if isinstance(cpu, int) else set(cpu)
    before = os.times()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True,
                          preexec_fn=lambda: os.sched_setaffinity(0, cpus))
    wall = time.perf_counter() - t0
    after = os.times()
    if proc.returncode != 0:
        raise RuntimeError(f'{cmd[:4]} failed ({proc.returncode}): {proc.stderr[-400:]}')
    child_cpu = (after.children_user - before.children_user
                 + after.children_system - before.children_system)
    return wall, child_cpu, proc.stdout


def bench_e2e(n, formats, repeat, tmp, cpus=None):
    """Process start to exit: ``can decode`` (warm DBC cache) vs the python-can + cantools peer.

    Both processes run on the same CPUs: one (the default) or ``cpus`` (a set; the peer is
    single-threaded, ``can decode`` parses blocks in one thread per CPU it may use).
    """
    from nodes.can import synth
    from nodes.can.dbc import load_dbc
    dbc = CAN_DIR / 'ev_example.dbc'
    frames = synth.random_frames(load_dbc(dbc), n, seed=2, unknown=0.05)
    cpu = max(os.sched_getaffinity(0)) if not cpus else set(cpus)
    env = _process_env(tmp)
    ours_cmd = [sys.executable, '-m', 'nodes.cli', 'can', 'decode']
    out = []
    for suffix in formats:
        path = Path(tmp) / f'e2e{suffix}'
        count = len(frames) if suffix != '.mf4' else min(len(frames), MF4_FRAMES)
        write_log(path, frames if count == len(frames) else frames.take(slice(0, count)))
        shutil.rmtree(Path(tmp) / 'cache', ignore_errors=True)
        load0 = load_average()
        cmd = ours_cmd + [str(path), '--dbc', str(dbc), '--json']
        cold, cold_cpu, text = _timed(cmd, env, cpu)
        summary = json.loads(text)
        ours, ours_cpu, peer, peer_cpu = [], [], [], []
        for _ in range(repeat):
            wall, c, text = _timed(cmd, env, cpu)
            ours.append(wall)
            ours_cpu.append(c)
            assert json.loads(text)['dbc_cache']['status'] == 'hit'
            wall, c, text = _timed([sys.executable, str(Path(__file__).resolve()), '--peer',
                                    str(path), str(dbc)], env, cpu)
            peer.append(wall)
            peer_cpu.append(c)
            decoded_peer = int(text.split()[-1])
        row = {'format': suffix, 'frames': count, 'bytes': path.stat().st_size,
               'decoded': summary['decoded_frames'], 'decoded_peer': decoded_peer,
               'per_line_frames': summary['log_read']['per_line_frames'],
               'cold_s': cold, 'cold_cpu_s': cold_cpu,
               'ours_s': min(ours), 'ours_median_s': float(np.median(ours)),
               'ours_cpu_s': min(ours_cpu), 'peer_s': min(peer),
               'peer_median_s': float(np.median(peer)), 'peer_cpu_s': min(peer_cpu),
               'ours_fps': count / min(ours), 'peer_fps': count / min(peer),
               'speedup': min(peer) / min(ours),
               'speedup_median': float(np.median(peer) / np.median(ours)),
               'speedup_cpu': min(peer_cpu) / min(ours_cpu),
               'cpus': 1 if isinstance(cpu, int) else len(cpu),
               'load_before': load0, 'load_after': load_average()}
        out.append(row)
        print(f"  {suffix}: ours {count / min(ours) / 1e6:.2f} M/s ({min(ours):.3f} s), peer "
              f"{count / min(peer) / 1e6:.3f} M/s ({min(peer):.2f} s), x{row['speedup']:.1f} "
              f"(median x{row['speedup_median']:.1f}, CPU x{row['speedup_cpu']:.1f}); cold "
              f"{cold:.2f} s; load {load0}-{row['load_after']}", file=sys.stderr)
        path.unlink()
    return out


def bench_outputs(n, repeat, tmp):
    """``can decode`` of a candump log as a process: summary only vs ``--out`` CSV / Parquet."""
    from nodes.can import synth
    from nodes.can.dbc import load_dbc
    dbc = CAN_DIR / 'ev_example.dbc'
    frames = synth.random_frames(load_dbc(dbc), n, seed=2, unknown=0.05)
    cpu = max(os.sched_getaffinity(0))
    env = _process_env(tmp)
    path = Path(tmp) / 'out_bench.log'
    write_log(path, frames)
    cmd = [sys.executable, '-m', 'nodes.cli', 'can', 'decode', str(path), '--dbc', str(dbc),
           '--json']
    _timed(cmd, env, cpu)                                   # fill the DBC cache
    load0 = load_average()
    row = {'format': '.log', 'frames': n}
    for name, extra in (('summary', []), ('csv', ['--out', str(Path(tmp) / 'o.csv')]),
                        ('parquet', ['--out', str(Path(tmp) / 'o.parquet')])):
        walls, cpus = [], []
        for _ in range(repeat):
            for f in Path(tmp).glob('o.*'):
                f.unlink()
            wall, c, text = _timed(cmd + extra, env, cpu)
            walls.append(wall)
            cpus.append(c)
        row[f'{name}_s'], row[f'{name}_cpu_s'] = min(walls), min(cpus)
        if extra:
            row[f'{name}_bytes'] = Path(extra[1]).stat().st_size
        if name == 'csv':
            with open(extra[1], 'rb') as handle:
                row['rows'] = sum(1 for _ in handle) - 1
    row.update(load_before=load0, load_after=load_average())
    print(f"  outputs: summary {row['summary_s']:.2f} s, CSV {row['csv_s']:.2f} s, Parquet "
          f"{row['parquet_s']:.2f} s ({row['rows']} rows); load {load0}", file=sys.stderr)
    return row


def _speed_payloads(n):
    """VEHICLE_DYNAMICS payloads whose speed encodes the sequence number (and the topic value)."""
    from nodes.can.dbc import load_dbc
    dyn = load_dbc(CAN_DIR / 'ev_example.dbc').get_message_by_name('VEHICLE_DYNAMICS')
    payloads = [dyn.encode({'VehicleSpeed': (k % 65000) * 0.01, 'LongAccel': 0, 'RoadGrade': 0,
                            'BrakePressed': 0, 'DynCounter': 0}) for k in range(n)]
    expect = {round(((k % 65000) * 0.01) / 3.6, 9): k for k in range(n)}
    return dyn.frame_id, payloads, expect


def latency_worker(rate_hz, load_fps, duration_s, out_path):
    """Child process: the bridge on a virtual bus plus a paced sender; writes send times.

    Waits until the probe (another process) subscribes, sends ``rate_hz`` speed frames per
    second with unmapped frames filling up to ``load_fps``, records ``time.monotonic_ns`` at
    each speed frame (CLOCK_MONOTONIC, comparable across processes) and the bridge counters.
    """
    import can
    import rclpy
    from nodes.can_bridge import build_node
    n = int(rate_hz * duration_s)
    frame_id, payloads, _ = _speed_payloads(n)
    channel = f'bench_can_{os.getpid()}'
    rclpy.init()
    bridge = build_node(params={'interface': 'virtual', 'channel': channel,
                                'map_file': str(CAN_DIR / 'ev_example_map.yaml')})
    deadline = time.monotonic() + 20
    while bridge.pubs['vehicle/speed'].get_subscription_count() == 0 and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    bus = can.Bus(interface='virtual', channel=channel)
    filler = max(0, int(load_fps / rate_hz) - 1)
    fill = can.Message(arbitration_id=0x700, is_extended_id=False, data=bytes(8))
    sent = []
    t0 = time.monotonic()
    for k in range(n):
        delay = t0 + k / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for _ in range(filler):
            bus.send(fill)
        sent.append(time.monotonic_ns())
        bus.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=payloads[k]))
    time.sleep(2.0)
    snapshot = bridge.core.snapshot()
    bus.shutdown()
    bridge.destroy_node()
    rclpy.shutdown()
    Path(out_path).write_text(json.dumps({'sent': sent, 'frames': snapshot['frames'],
                                          'queue_drops': snapshot['queue_drops']}))
    return 0


def bench_latency(rate_hz, load_fps, duration_s):
    """Bridge latency frame -> topic, bridge and probe in separate processes."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    n = int(rate_hz * duration_s)
    _, _, expect = _speed_payloads(n)
    recv = np.full(n, -1, dtype=np.int64)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    probe = rclpy.create_node('bench_probe', context=ctx)
    executor.add_node(probe)

    def on_speed(msg):
        now = time.monotonic_ns()
        k = expect.get(round(msg.data, 9))
        if k is not None and recv[k] < 0:
            recv[k] = now

    probe.create_subscription(Float64, 'vehicle/speed', on_speed,
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'sent.json'
        env = dict(os.environ, PYTHONPATH=str(REPO))
        proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()),
                                 '--latency-worker', str(rate_hz), str(load_fps),
                                 str(duration_s), str(out)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while proc.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        worker = json.loads(out.read_text()) if out.exists() else None
    probe.destroy_node()
    rclpy.shutdown(context=ctx)
    if worker is None:
        raise RuntimeError(f'latency worker failed (exit {proc.returncode})')
    sent = np.array(worker['sent'], dtype=np.int64)
    ok = recv >= 0
    lat_ms = (recv[ok] - sent[ok]) * 1e-6
    return {'rate_hz': rate_hz, 'bus_load_fps': max(load_fps, rate_hz), 'samples': n,
            'lost': int((~ok).sum()), 'queue_drops': worker['queue_drops'],
            'frames': worker['frames'],
            'median_ms': float(np.median(lat_ms)) if ok.any() else None,
            'p95_ms': float(np.percentile(lat_ms, 95)) if ok.any() else None,
            'p99_ms': float(np.percentile(lat_ms, 99)) if ok.any() else None,
            'max_ms': float(lat_ms.max()) if ok.any() else None}


def main(argv=None):
    """Run the benchmarks, print a markdown table, write JSON."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--quick', action='store_true', help='small smoke-sized run')
    p.add_argument('--frames', type=int, default=None, help='frames per decode benchmark')
    p.add_argument('--out', type=Path, default=None, help='JSON output path')
    p.add_argument('--log-frames', type=int, default=None,
                   help='frames per log file of the end-to-end benchmark (default --frames)')
    p.add_argument('--sections', default='decode,logs,e2e,outputs,latency',
                   help='comma-separated: decode, logs, e2e, outputs, latency (others keep '
                        'their last results in the JSON)')
    p.add_argument('--e2e-frames', type=int, default=None,
                   help='frames per log of the process end-to-end benchmark (default 850000)')
    p.add_argument('--formats', default='.log,.asc,.trc,.csv,.blf,.mf4',
                   help='log formats of the logs and e2e sections')
    p.add_argument('--repeat', type=int, default=None, help='repetitions (default 3, quick 1)')
    p.add_argument('--e2e-cpus', choices=('one', 'all'), default='one',
                   help='CPUs of both e2e processes: one (pinned, the default) or all the CPUs '
                        'this benchmark may use (JSON key e2e_all_cpus)')
    p.add_argument('--peer', nargs=2, metavar=('LOG', 'DBC'), help=argparse.SUPPRESS)
    p.add_argument('--latency-worker', nargs=4, metavar=('RATE', 'LOAD', 'DURATION', 'OUT'),
                   help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.latency_worker:
        rate, load, duration, out = args.latency_worker
        return latency_worker(float(rate), float(load), float(duration), out)
    if args.peer:
        return peer_process(*args.peer)
    quick = args.quick or os.environ.get('BENCH_QUICK') == '1'
    n = args.frames or (100_000 if quick else 1_000_000)
    repeat = args.repeat or (1 if quick else 3)
    sections = set(args.sections.split(','))
    formats = args.formats.split(',')
    try:
        import asammdf  # noqa: F401
    except ImportError:
        formats = [f for f in formats if f != '.mf4']
    out = args.out or HERE / 'results' / ('can_quick.json' if quick else 'can.json')
    result = json.loads(out.read_text()) if out.exists() else {}
    result['machine'] = machine()
    cpus = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cpus)})          # decode and read numbers are per core
    e2e_key, e2e_cpus = ('e2e', None) if args.e2e_cpus == 'one' else ('e2e_all_cpus', cpus)
    if 'decode' in sections:
        result['decode'] = [bench_decode('ev_example.dbc', n, 0.05, repeat),
                            bench_decode('j1939_minimal.dbc', n, 0.0, repeat)]
    if 'logs' in sections:
        result.pop('read', None)
        with tempfile.TemporaryDirectory() as tmp:
            result['logs'] = bench_logs(args.log_frames or (50_000 if quick else n), formats,
                                        repeat, tmp)
    if 'outputs' in sections:
        with tempfile.TemporaryDirectory() as tmp:
            result['outputs'] = bench_outputs(args.e2e_frames or (50_000 if quick else 850_000),
                                              repeat, tmp)
    if 'e2e' in sections:
        with tempfile.TemporaryDirectory() as tmp:
            result[e2e_key] = bench_e2e(args.e2e_frames or (50_000 if quick else 850_000),
                                        formats, repeat, tmp, e2e_cpus)
    os.sched_setaffinity(0, cpus)
    if 'latency' in sections:
        result['latency'] = [bench_latency(100, 100, 2 if quick else 10),
                             bench_latency(100, 8000, 2 if quick else 10),
                             bench_latency(1000, 8000, 2 if quick else 10)]
    m = result['machine']
    print(f"CAN benchmarks on {m['cpu']} ({m['cores']} cores), Python {m['python']}, "
          f"numpy {m['numpy']}, cantools {m['cantools']}, python-can {m['python_can']}\n")
    print('| DBC | frames | vectorised [M frames/s] | cantools loop [M frames/s] | speed-up |')
    print('|---|---:|---:|---:|---:|')
    for d in result.get('decode', []):
        print(f"| {d['dbc']} | {d['frames']} | {d['vectorised_fps'] / 1e6:.2f} | "
              f"{d['cantools_fps'] / 1e6:.3f} | {d['speedup']:.0f}x |")
    print('\n| log | frames | ours wall (CPU) [M frames/s] | python-can + cantools wall (CPU) '
          '[M frames/s] | speed-up wall (CPU) | CLI incl. start [M frames/s] | load |\n'
          '|---|---:|---:|---:|---:|---:|---:|')
    for r in result.get('logs', []):
        cli = f"{r['cli_fps'] / 1e6:.2f}" if r['cli_fps'] else 'failed'
        print(f"| {r['format']} | {r['frames']} | {r['ours_fps'] / 1e6:.2f} "
              f"({r.get('ours_cpu_fps', 0) / 1e6:.2f}) | {r['peer_fps'] / 1e6:.3f} "
              f"({r.get('peer_cpu_fps', 0) / 1e6:.3f}) | {r['speedup']:.1f}x "
              f"({r.get('speedup_cpu', 0):.1f}x) | {cli} | "
              f"{r['load_before']}-{r['load_after']} |")
    print('\n| log | frames | `can decode` process [s] | [M frames/s] | peer process [s] | '
          '[M frames/s] | speed-up best (median, CPU) | cold cache [s] | load |\n'
          '|---|---:|---:|---:|---:|---:|---:|---:|---:|')
    for r in result.get(e2e_key, []):
        print(f"| {r['format']} | {r['frames']} | {r['ours_s']:.3f} | {r['ours_fps'] / 1e6:.2f} "
              f"| {r['peer_s']:.2f} | {r['peer_fps'] / 1e6:.3f} | {r['speedup']:.1f}x "
              f"({r['speedup_median']:.1f}x, {r['speedup_cpu']:.1f}x) | {r['cold_s']:.2f} | "
              f"{r['load_before']}-{r['load_after']} |")
    o = result.get('outputs')
    if o:
        print(f"\n`can decode` of the {o['frames']}-frame candump log as a process: summary "
              f"only {o['summary_s']:.2f} s, --out CSV {o['csv_s']:.2f} s, --out Parquet "
              f"{o['parquet_s']:.2f} s ({o['rows']} rows)")
    print('\n| speed frames [Hz] | bus load [frames/s] | samples | lost | median [ms] | '
          'p95 [ms] | p99 [ms] | max [ms] |\n|---:|---:|---:|---:|---:|---:|---:|---:|')
    for r in result.get('latency', []):
        print(f"| {r['rate_hz']} | {r['bus_load_fps']} | {r['samples']} | {r['lost']} | "
              f"{r['median_ms']:.2f} | {r['p95_ms']:.2f} | {r['p99_ms']:.2f} | "
              f"{r['max_ms']:.2f} |")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + '\n')
    print(f'\nwrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
