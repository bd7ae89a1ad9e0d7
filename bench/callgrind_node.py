"""Instructions per speed callback of the estimator node counted by callgrind, A/B of trees.

CPU time on a shared host moves by ±30 % between runs, and more at one sample per 10 ms
(cold caches); the number of instructions executed does not. For each configuration and
tree this builds the node in-process (``build_node``, TwistStamped speed taken as
serialised bytes as in the console script, no subscriber on the outputs), calls its speed
callback ``--samples`` times on serialised messages and, under
``valgrind --tool=callgrind``, counts only the instructions executed inside that loop (the
messages are fed through ``itertools.starmap``, which nothing else in the process uses:
``--toggle-collect=starmap_next``): the raw speed read, the input cache, the model step,
every output's serialisation and publish (rclpy and the middleware included) and the
sample's bookkeeping. Imports, start-up and 50 warm-up samples are not counted. Not run by
``make bench`` (it needs valgrind; ~1 min per configuration and tree).

    python bench/callgrind_node.py [--before DIR] [--samples 300] [--configs ...]

Writes markdown to stdout and JSON to ``bench/results/node_callgrind.json``.
"""
import argparse
import collections
import itertools
import json
import os
import sys

from _callgrind import count_trees, instructions, report

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
CONFIGS = ('icev_compact', 'bev_compact', 'hev_parallel', 'hev_series', 'ebike')
DEFAULT_OUT = os.path.join(HERE, 'results', 'node_callgrind.json')


PARTS = ('callback', 'read', 'step', 'model', 'outputs', 'publish', 'publish_handle',
         'relay_publish')


def _publish_all(items):
    for pub, data in items:
        pub.publish(data)


def _publish_handles(items):
    for handle, data in items:
        with handle:
            handle.publish_raw(data)


def _parts(node, msgs, n):
    """``{part: (function, argument tuples)}``: the pieces of one callback, counted alone.

    ``read``: the raw speed read; ``step``: the input cache, the model step and the sample's
    bookkeeping (``EstimatorCore.step_speed`` + ``finish_speed``); ``model``: the model step
    alone (``OnlineEstimator.step``, no slope, no measured signals); ``outputs``: the output
    row, battery point and bytes of a stepped sample (no publish); ``publish``: one
    sample's publishes (``Publisher.publish`` of the node's bytes, every topic);
    ``publish_handle``: the same bytes through the publishers' handles
    (``with handle: handle.publish_raw``); ``relay_publish``: the benchmark relay's publish
    (one Float64 message object, rclpy's default publisher) once per sample.
    """
    from std_msgs.msg import Float64
    core = node.core
    read = node._read_speed or (lambda m: m)
    samples = [read(m) for m in msgs]
    base = samples[0].header.stamp

    def step(s):
        t = s.header.stamp.sec + s.header.stamp.nanosec * 1e-9
        core.finish_speed(core.step_speed(s.value, t, t))

    def model(s):
        core.est.step(s.header.stamp.sec + s.header.stamp.nanosec * 1e-9, s.value, 0.0, None)

    node._on_speed(msgs[0])
    relay_pub = node.create_publisher(Float64, 'energy/relay_power', 10)
    last = core.last_outputs

    def outputs(_):
        data = [node._float_pack(x) for x in core.output_row(last)]
        b = core.battery_point(last)
        if b is not None:
            data.append(node._battery_message(base, b))
        return data

    pubs = [pub for pub, _ in node._float_outs] + (
        [node.battery_pub] if node.battery_pub is not None else [])
    out = list(zip(pubs, outputs(None)))
    handles = [(pub.handle, data) for pub, data in out]

    return {
        'read': (read, [(m,) for m in msgs[1:n + 1]]),
        'step': (step, [(s,) for s in samples[1:n + 1]]),
        'model': (model, [(s,) for s in samples[1:n + 1]]),
        'outputs': (outputs, [(None,)] * n),
        'publish': (_publish_all, [(out,)] * n),
        'publish_handle': (_publish_handles, [(handles,)] * n),
        'relay_publish': (lambda x: relay_pub.publish(Float64(data=x)),
                          [(float(k),) for k in range(n)]),
    }


def child(tree, config, n, part='callback'):
    """Call the node's speed callback ``n`` times through ``itertools.starmap`` (counted).

    ``part``: another piece of the callback counted alone instead (:func:`_parts`).
    """
    sys.path.insert(0, tree)
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.serialization import serialize_message
    from nodes.estimator_node import build_node, config_params
    from nodes.ros.msgs import s_to_stamp
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    params = config_params(config)
    params['node.speed_type'] = 'twist'
    node = build_node(context=ctx, params=params, node_name='callgrind_node')
    msgs = []
    for k in range(n + 71):
        m = TwistStamped()
        m.header.stamp = s_to_stamp(1000.0 + 0.01 * k)
        m.twist.linear.x = 5.0 + 3.0 * ((k % 200) / 200.0) + (0.0 if config == 'ebike' else 5.0)
        msgs.append(serialize_message(m) if node._read_speed is not None else m)
    for m in msgs[:50]:
        node._on_speed(m)
    if part == 'callback':
        fn, args = node._on_speed, [(m,) for m in msgs[50:50 + n]]
    else:          # 20 more warm-up calls of the piece, then n counted
        fn, args = _parts(node, msgs[50:], n + 20)[part]
        for a in args[:20]:
            fn(*a)
        args = args[20:]
    collections.deque(itertools.starmap(fn, args), maxlen=0)
    bad = {k: c for k, c in node.core.est.state.counters.items()
           if k not in ('ok', 'first') and c}
    node.destroy_node()
    rclpy.shutdown(context=ctx)
    if bad:
        raise SystemExit(f'samples not integrated: {bad}')


def count(tree, config, n, keep=None, part='callback'):
    """Instructions counted by callgrind in :func:`child` run on ``tree``.

    ``keep``: a directory to copy the callgrind output file to (for ``callgrind_annotate``).
    ``ROS_PYTHON_CHECK_FIELDS`` is left out: rclpy's default, as for the console script.
    """
    return instructions(__file__, tree, config, ['--samples', str(n), '--part', part],
                        keep=keep,
                        drop_env=('ROS_PYTHON_CHECK_FIELDS',))


def split(args):
    """Print instructions per callback of each piece (:func:`_parts`), per configuration."""
    rows = {}
    for config in args.configs:
        rows[config] = {part: count(ROOT, config, args.samples, part=part) / args.samples
                        for part in PARTS}
        print(config, rows[config], file=sys.stderr, flush=True)
    print(f'instructions per callback by piece (callgrind, {args.samples} samples)\n')
    print('| config | ' + ' | '.join(PARTS) + ' | callback - read - step - outputs - publish |')
    print('|---|' + '---:|' * (len(PARTS) + 1))
    for config, r in rows.items():
        rest = r['callback'] - r['read'] - r['step'] - r['outputs'] - r['publish']
        print(f'| {config} | ' + ' | '.join(f'{r[p]:,.0f}' for p in PARTS) + f' | {rest:,.0f} |')
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out.replace('.json', '_split.json'), 'w') as fh:
        json.dump(dict(samples=args.samples, instructions_per_callback=rows), fh, indent=1)


def main(argv=None):
    """Count both trees per configuration; print the table, write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--before', help='code tree to compare with')
    parser.add_argument('--samples', type=int, default=300)
    parser.add_argument('--configs', nargs='+', default=list(CONFIGS))
    parser.add_argument('--out', default=DEFAULT_OUT)
    parser.add_argument('--keep', metavar='DIR', help='keep the callgrind output files here')
    parser.add_argument('--split', action='store_true',
                        help='count the pieces of a callback alone as well (this tree only): '
                        + ', '.join(PARTS[1:]))
    parser.add_argument('--child', nargs=2, metavar=('TREE', 'CONFIG'), help=argparse.SUPPRESS)
    parser.add_argument('--part', default='callback', choices=PARTS, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child[0], args.child[1], args.samples, args.part)
        return
    if args.split:
        return split(args)
    rows = count_trees(args.configs, args.before, ROOT,
                       lambda tree, config: count(tree, config, args.samples, args.keep)
                       / args.samples)
    report(rows, f'instructions per speed callback (callgrind, {args.samples} samples at '
           '100 Hz stamps)', 'instructions per callback', args.before, args.out,
           dict(samples=args.samples, instructions_per_callback=rows))


if __name__ == '__main__':
    main()
