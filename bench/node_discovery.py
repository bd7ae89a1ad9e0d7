"""How long after its first subscriber a new publisher sees its second one (benchmark only).

The latency runs of ``bench_node_latency.py`` create a fresh driver (a new DDS participant)
per case and, with ``sim:NAME``, two subscribers of its ``vehicle/speed``: the node and its
relay. This starts both once (as the bench does), then ``--rounds`` times creates a new
driver participant with the bench's publisher and records when its subscription count
reached 1 and 2. A run that waits for the first match only and then 1.5 s starts before the
second subscriber has matched whenever the second comes more than 1.5 s after the first:
that subscriber's first samples never reach it.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/node_discovery.py [--rounds 60]
        [--config ebike] [--out bench/results/node_discovery.json]
"""
import argparse
import json
import os
from pathlib import Path
import sys
import time

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_node_latency as bnl  # noqa: E402


def main(argv=None):
    """Start the node and its relay, measure ``--rounds`` new drivers, print and save."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--rounds', type=int, default=60)
    p.add_argument('--config', default='ebike')
    p.add_argument('--out', default=str(HERE / 'results' / 'node_discovery.json'))
    args = p.parse_args(argv)
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import TwistStamped
    procs = [bnl.start_estimator(args.config, False, 'discovery'),
             bnl.start_estimator(bnl.RELAY_OF + args.config, False, 'peer', prefix=bnl.PEER)]
    rows = []
    load0 = os.getloadavg()[0]
    try:
        for _ in range(args.rounds):
            ctx = rclpy.Context()
            rclpy.init(context=ctx)
            node = rclpy.create_node('bench_driver', context=ctx,
                                     start_parameter_services=False)
            pub = node.create_publisher(TwistStamped, 'vehicle/speed', QoSProfile(
                depth=1000, reliability=ReliabilityPolicy.RELIABLE))
            rows.append(bnl.match_times(pub, 10.0, 2))
            node.destroy_node()
            rclpy.shutdown(context=ctx)
            time.sleep(0.3)
    finally:
        for pr in procs:
            pr.send_signal(2)
            try:
                pr.wait(timeout=10)
            except Exception:  # noqa: BLE001 - a benchmark's cleanup
                pr.kill()
    g = np.array(rows, dtype=float)
    gap = g[:, 1] - g[:, 0]
    res = {'benchmark': 'node_discovery', 'machine': bnl.machine(),
           'config': args.config, 'rounds': args.rounds,
           'load_average_1min': [load0, os.getloadavg()[0]],
           'first_match_s': {'median': float(np.nanmedian(g[:, 0])),
                             'max': float(np.nanmax(g[:, 0]))},
           'second_after_first_s': {'median': float(np.nanmedian(gap)),
                                    'p90': float(np.nanpercentile(gap, 90)),
                                    'max': float(np.nanmax(gap)),
                                    'over_1_5_s': int((gap > 1.5).sum()),
                                    'unmatched': int(np.isnan(gap).sum())},
           'match_times_s': g.tolist()}
    print(f'first match: median {res["first_match_s"]["median"]:.3f} s, max '
          f'{res["first_match_s"]["max"]:.3f} s; second after first: median '
          f'{res["second_after_first_s"]["median"]:.3f} s, p90 '
          f'{res["second_after_first_s"]["p90"]:.3f} s, max '
          f'{res["second_after_first_s"]["max"]:.3f} s; over 1.5 s in '
          f'{res["second_after_first_s"]["over_1_5_s"]} of {args.rounds}')
    Path(args.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
