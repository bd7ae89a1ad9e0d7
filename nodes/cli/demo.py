"""``make demo``: the main job end to end on the bundled example vehicles.

For every example vehicle: ``make-bag`` from a standard cycle (default WLTC class 3b, 1 Hz:
speed, slope and CAN-like machine torque/speed topics), ``replay`` of that bag through the live
``energy_estimator`` node over DDS (loopback, ``/clock`` sim time, lock-stepped), and
``evaluate`` of the same bag offline as a cross-check (online and offline must agree). Prints
the summary table of the live runs and writes ``DIR/demo.png``, ``DIR/summary.json`` and the
bags under ``DIR/bags/``.

The demo ends with a small fleet run: nine bags of three vehicles through ``vehicle-energy
fleet run`` on a Dask LocalCluster of two workers, then ``fleet report`` (``DIR/fleet/``;
``--no-fleet`` skips it).

``--mode simulate`` runs the physics alone (``simulate`` over the cycle, no ROS), as the first
demo did; it is also the fallback when rclpy is not importable.
"""
import argparse
import json
import os
from pathlib import Path
import shutil
import sys
import time

from energy_models import build_powertrain, simulate

from nodes.common.config import load_config, share_dir
from nodes.common.cycles import load_cycle
from nodes.common.plots import plot_runs
from nodes.common.report import table

EXAMPLES = ('icev_compact', 'bev_compact', 'hev_parallel', 'hev_series', 'ebike', 'bicycle')
BIKE_KINDS = ('bicycle', 'ebike')
BIKE_MAX_SPEED_MPS = 30 / 3.6      # cyclists ride the cycle's shape scaled to 30 km/h top speed
COMPARE = ('fuel_energy_j', 'battery_energy_j', 'metabolic_energy_j', 'wheel_energy_j',
           'soc_final', 'equivalence_factor_final')


def _rel_diff(a, b):
    worst = 0.0
    for k in COMPARE:
        x, y = a.get(k), b.get(k)
        if x is None or y is None:
            continue
        worst = max(worst, abs(x - y) / max(abs(y), 1e-9))
    return worst


def run_simulate(configs, name, t, v, slope):
    """The physics-only demo: ``simulate`` each config over the cycle."""
    summaries, runs = [], []
    for c in configs:
        cfg = load_config(c)
        res = simulate(build_powertrain(cfg), t, v, slope)
        summaries.append(dict(res.summary, cycle=name, config=c))
        runs.append((cfg['vehicle.name'], res.outputs))
    return summaries, runs


def bike_cycle(cycle, out):
    """CSV of ``cycle`` with speeds scaled to a top speed of 30 km/h; returns (path, label)."""
    import numpy as np
    name, t, v, slope = load_cycle(cycle)
    k = BIKE_MAX_SPEED_MPS / max(float(np.max(v)), 1e-9)
    path = Path(out) / f'{name}_bike.csv'
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.column_stack([t, v * k, slope]), delimiter=',', fmt='%.9g',
               header='time_s,speed_mps,slope_rad', comments='')
    return str(path), f'{name} x{k:.2f}'


def run_replay(configs, cycle, name, out, rate_hz):
    """make-bag -> replay (live node) -> evaluate (offline) for each config.

    Cyclists (bicycle, pedelec) ride the cycle scaled to a 30 km/h top speed.
    """
    import rclpy
    from nodes.bags.synth import make_bag
    from nodes.common.config import node_parameters
    from nodes.bags.evaluate import evaluate_bag
    from nodes.bags.replay import replay_bag
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    bags = out / 'bags'
    if bags.exists():
        shutil.rmtree(bags)
    summaries, runs = [], []
    # the demo prints its own lines: the replayed nodes' start-up INFO would interleave them
    # ("[INFO] [...] [vehicle_energy_replay_...energy_estimator]: ... publishing ..."); their
    # warnings and errors still show
    from rclpy.logging import LoggingSeverity, set_logger_level
    set_logger_level('', LoggingSeverity.WARN)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        for c in configs:
            pt = build_powertrain(load_config(c))
            cyc, label = cycle, name
            if pt.kind in BIKE_KINDS:
                cyc, label = bike_cycle(cycle, bags)
            bag = make_bag(bags / c, cyc, c, rate_hz=rate_hz)['bag']
            live = replay_bag(bag, c, context=context, out_dir=bags / f'{c}_replay')
            off = evaluate_bag(bag, pt, progress=False,
                               node_params=node_parameters(c), keep_outputs=True)
            diff = _rel_diff(live.summary, off.summary)
            rep = live.report
            summaries.append(dict(live.summary, cycle=label, config=c,
                                  replay_real_time_factor=rep['real_time_factor'],
                                  replay_messages=rep['messages_played'],
                                  offline_max_rel_diff=diff))
            runs.append((load_config(c)['vehicle.name'], off.outputs))
            print(f'  {c}: {rep["messages_played"]} messages replayed in {rep["wall_s"]:.1f} s '
                  f'(x{rep["real_time_factor"]:.0f} real time); live vs offline max relative '
                  f'difference {diff:.1e}', flush=True)
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
    return summaries, runs


def make_output_dir(out):
    """Create the output directory ``out`` with a ``COLCON_IGNORE`` marker inside.

    The marker keeps colcon's package discovery out of the demo's outputs (its bags and
    files) when a workspace crawl reaches them; an existing marker is left as it is.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    marker = out / 'COLCON_IGNORE'
    if not marker.exists():
        marker.touch()
    return out


FLEET_VEHICLES = """\
# demo fleet: vehicle id and config by path pattern
vehicles:
  van-ev: {config: bev_compact, paths: ['*/van-ev/*']}
  van-ice: {config: icev_compact, paths: ['*/van-ice/*']}
  van-hev: {config: hev_parallel, paths: ['*/van-hev/*']}
"""
FLEET_T0_S = 1_777_000_000.0         # 2026-04-24 UTC: the demo trips are one a day from there


def run_fleet(out, workers=2):
    """A small fleet run: 9 bags of 3 vehicles (udds/hwfet, one a day) on a LocalCluster.

    ``vehicle-energy fleet run`` into ``out/fleet/dataset``, then ``fleet report``; returns
    the exit code of the run.
    """
    from nodes.bags.synth import make_bag
    from nodes.cli.main import main as cli
    root = Path(out) / 'fleet'
    if root.exists():
        shutil.rmtree(root)
    src = root / 'bags'
    for v, config in (('van-ev', 'bev_compact'), ('van-ice', 'icev_compact'),
                      ('van-hev', 'hev_parallel')):
        for day in range(3):
            make_bag(src / v / f'trip{day}', ('udds', 'hwfet')[day % 2], config,
                     start_s=FLEET_T0_S + 86400.0 * day + 3600.0 * len(v))
    (root / 'vehicles.yaml').write_text(FLEET_VEHICLES)
    dataset = root / 'dataset'
    print(f'\nfleet: 9 bags of 3 vehicles on a Dask LocalCluster of {workers} workers '
          f'(vehicle-energy fleet run {src} --vehicles {root / "vehicles.yaml"} --out '
          f'{dataset})', flush=True)
    rc = cli(['fleet', 'run', str(src), '--vehicles', str(root / 'vehicles.yaml'), '--out',
              str(dataset), '--workers', str(workers), '--no-dashboard', '--quiet'])
    if rc == 0:
        rc = cli(['fleet', 'report', str(dataset), '--out', str(root / 'report')])
    return rc


def main(argv=None):
    """Run the demo; returns an exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='demo_out', help='output directory')
    ap.add_argument('--cycle', default='wltc3b', help='bundled cycle or CSV')
    ap.add_argument('--configs', nargs='*', default=None,
                    help='configs to run (default: every bundled example that exists)')
    ap.add_argument('--mode', choices=('replay', 'simulate'), default='replay',
                    help='replay: bag through the live node (default); simulate: physics only')
    ap.add_argument('--rate', type=float, default=1.0, metavar='HZ',
                    help='sample rate of the demo bags (replay mode)')
    ap.add_argument('--no-fleet', action='store_true',
                    help='skip the closing fleet run (Dask LocalCluster)')
    args = ap.parse_args(argv)
    out = make_output_dir(args.out)
    configs = args.configs or [c for c in EXAMPLES
                               if (share_dir() / 'config' / f'{c}.yaml').is_file()]
    name, t, v, slope = load_cycle(args.cycle)
    mode = args.mode
    if mode == 'replay':
        try:
            import rclpy  # noqa: F401
            import rosbags  # noqa: F401
        except ImportError as exc:
            print(f'replay unavailable ({exc}): simulating instead', file=sys.stderr)
            mode = 'simulate'
    t0 = time.perf_counter()
    if mode == 'replay':
        print(f'vehicle_energy demo: {name} bags at {args.rate:g} Hz replayed through the live '
              f'energy_estimator (DDS on loopback, /clock sim time), checked offline\n')
        summaries, runs = run_replay(configs, args.cycle, name, out, args.rate)
    else:
        summaries, runs = run_simulate(configs, name, t, v, slope)
    elapsed = time.perf_counter() - t0
    print(f'\nvehicle_energy demo: {len(configs)} vehicles over {name} '
          f'({len(t)} cycle samples, {mode}, {elapsed:.1f} s)\n')
    print(table(summaries))
    png = plot_runs(runs, out / 'demo.png', title=f'{name}: {", ".join(configs)}')
    (out / 'summary.json').write_text(json.dumps(summaries, indent=2))
    print(f'\nplot: {png}\nsummary: {out / "summary.json"}')
    rc = 0
    if mode == 'replay':
        worst = max(s['offline_max_rel_diff'] for s in summaries)
        ok = worst < 1e-9
        print(f'live replay vs offline evaluate: max relative difference {worst:.1e} '
              f'({"agree" if ok else "DISAGREE"})')
        rc = 0 if ok else 1
    if not args.no_fleet:
        try:
            import distributed  # noqa: F401
            import rosbags  # noqa: F401,F811
        except ImportError as exc:
            print(f'fleet run skipped ({exc})', file=sys.stderr)
        else:
            rc = rc or run_fleet(out)
    return rc


if __name__ == '__main__':
    sys.exit(main())
