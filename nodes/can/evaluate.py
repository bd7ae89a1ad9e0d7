"""``vehicle-energy can evaluate``: energy of a trip from decoded CAN signals.

The decoded topics (see :mod:`nodes.can.signal_map`) become a sampled profile on the clock of
``vehicle/speed``; the physics of :mod:`energy_models` then runs three times over it:

* ``measured``: measured machine torque and speed (fuel power through the Willans model, motor
  power through the motor model) and measured terminal power V·I where the bus has them;
* ``fuel_rate``: as ``measured`` plus the measured fuel rate x density x LHV as fuel power
  (only when ``powertrain/fuel_rate`` is mapped);
* ``estimated``: the backward estimate from vehicle speed (and slope) alone.

No physics is computed here: this module aligns signals in time and converts units.
"""
from nodes.common.lazy import lazy

np = lazy('numpy')      # imported when first used: `vehicle-energy --help` stays fast

#: measured signal of energy_models -> topic that carries it (SI)
MEASURED_TOPICS = {
    'engine_torque_nm': 'powertrain/engine_torque',
    'engine_speed_radps': 'powertrain/engine_speed',
    'motor_torque_nm': 'powertrain/motor_torque',
    'motor_speed_radps': 'powertrain/motor_speed',
    'battery_power_w': 'battery/power',
}
LITRES_PER_M3 = 1000.0


def sample_at(t_src, v_src, t, max_age_s):
    """Latest ``v_src`` at or before each ``t`` if at most ``max_age_s`` old, else NaN."""
    t_src, v_src = np.asarray(t_src, float), np.asarray(v_src, float)
    t = np.asarray(t, float)
    if len(t_src) == 0:
        return np.full(len(t), np.nan)
    idx = np.searchsorted(t_src, t, side='right') - 1
    have = idx >= 0
    safe = np.maximum(idx, 0)
    fresh = have & (t - t_src[safe] <= max_age_s)
    return np.where(fresh, v_src[safe], np.nan)


def profile_from_topics(topics, max_age_s=1.0):
    """Build ``(t_abs, speed_mps, slope_rad, measured)`` on the ``vehicle/speed`` clock.

    Repeated speed timestamps keep the last sample. Raises ValueError when there is no
    usable speed signal.
    """
    if 'vehicle/speed' not in topics or len(topics['vehicle/speed'][0]) < 2:
        raise ValueError('the decoded log has fewer than two vehicle/speed samples: map a '
                         'vehicle speed signal (topic vehicle/speed) in the signal map')
    t, v = topics['vehicle/speed']
    last = np.r_[t[1:] != t[:-1], True]
    t, v = t[last], v[last]
    slope = 0.0
    if 'vehicle/slope' in topics:
        slope = np.nan_to_num(sample_at(*topics['vehicle/slope'], t, max_age_s))
    measured = {}
    for name, topic in MEASURED_TOPICS.items():
        if topic in topics:
            measured[name] = sample_at(*topics[topic], t, max_age_s)
    return t, v, slope, measured


def fuel_power_w(topics, t, cfg, max_age_s=1.0):
    """Measured fuel power [W] = fuel rate [m^3/s] x density x LHV, on times ``t`` (or None)."""
    if 'powertrain/fuel_rate' not in topics:
        return None
    rate = sample_at(*topics['powertrain/fuel_rate'], t, max_age_s)
    kg_per_m3 = cfg['engine.fuel_density_kgpl'] * LITRES_PER_M3
    return rate * kg_per_m3 * cfg['engine.fuel_lhv_jpkg']


def evaluate_topics(topics, cfg, max_age_s=1.0):
    """Run the three evaluations; returns ``(result dict, runs for plotting)``."""
    from energy_models import build_powertrain, simulate
    t_abs, speed, slope, measured = profile_from_topics(topics, max_age_s)
    t = t_abs - t_abs[0]
    powertrain = build_powertrain(cfg)
    used = {k: v for k, v in measured.items()
            if (k.startswith('engine') and powertrain.has_engine)
            or (not k.startswith('engine') and powertrain.has_battery)}
    estimated = simulate(powertrain, t, speed, slope)
    primary = simulate(powertrain, t, speed, slope, measured=used)
    runs = [('estimated', estimated.outputs), ('CAN measured', primary.outputs)]
    result = dict(primary.summary)
    result['estimated'] = estimated.summary
    result['start_time'] = float(t_abs[0])
    result['samples'] = int(len(t))
    result['coverage'] = {k: float(np.mean(np.isfinite(v[1:]))) if len(v) > 1 else 0.0
                          for k, v in used.items()}
    comparison = {}
    pf = fuel_power_w(topics, t_abs, cfg, max_age_s) if powertrain.has_engine else None
    if pf is not None:
        with_rate = simulate(powertrain, t, speed, slope, measured=dict(used, fuel_power_w=pf))
        runs.append(('CAN fuel rate', with_rate.outputs))
        result['fuel_rate'] = {k: with_rate.summary.get(k) for k in (
            'fuel_energy_j', 'fuel_l', 'fuel_l_per_100km')}
        result['coverage']['fuel_power_w'] = float(np.mean(np.isfinite(pf[1:])))
        comparison['fuel_energy_j'] = {'measured': primary.summary['fuel_energy_j'],
                                       'fuel_rate': with_rate.summary['fuel_energy_j'],
                                       'estimated': estimated.summary['fuel_energy_j']}
    elif powertrain.has_engine:
        comparison['fuel_energy_j'] = {'measured': primary.summary['fuel_energy_j'],
                                       'estimated': estimated.summary['fuel_energy_j']}
    if powertrain.has_battery:
        comparison['battery_energy_j'] = {'measured': primary.summary['battery_energy_j'],
                                          'estimated': estimated.summary['battery_energy_j']}
    result['comparison'] = comparison
    return result, runs


def register(can_sub, add_common, source_address_arg):
    """Add ``can evaluate`` to the ``can`` sub-parsers."""
    e = can_sub.add_parser(
        'evaluate', help='energy from decoded CAN signals vs the estimate from speed',
        description='Decode a log, then run the vehicle model with the measured torque/speed '
                    '(Willans fuel power, motor power), measured V·I and fuel rate, and '
                    'compare with the backward estimate from vehicle speed alone.')
    add_common(e, True)
    e.add_argument('--map', help='signal map YAML (must map vehicle/speed)')
    e.add_argument('--config', '-c', required=True,
                   help='vehicle YAML (ROS params file) or bundled name')
    e.add_argument('--set', dest='overrides', action='append', default=[],
                   metavar='KEY=VALUE', help='override a vehicle parameter (repeatable)')
    e.add_argument('--source-address', type=source_address_arg, default=None,
                   help='J1939: use only frames from this source address')
    e.add_argument('--max-age', type=float, default=None, metavar='S',
                   help='oldest measured value used for a speed sample [s] '
                        "(default: the map's max_age_s)")
    e.add_argument('--json', action='store_true', help='print one JSON object')
    e.add_argument('--plot', metavar='PNG', help='plot estimated vs measured')
    e.add_argument('--csv', metavar='CSV', help='write per-interval outputs (measured run)')
    e.set_defaults(func=run)


def evaluate_log(log, config, overrides=(), signal_map=None, dbc=None, channel=None,
                 source_address=None, max_age_s=None, reader='auto'):
    """``can evaluate`` of one log: ``(result dict, runs for plotting)``.

    ``signal_map`` (required) and ``dbc`` are paths or bundled names (a map may name its DBC);
    ``source_address`` and ``max_age_s`` default to the map's. Bad lines and damage of the
    log are in the result's ``bad_lines`` and ``log_read``.
    """
    from types import SimpleNamespace
    from nodes.can.inputs import load_inputs
    from nodes.common.config import load_config
    from nodes.can.offline import decode_log
    database, bound = load_inputs(SimpleNamespace(map=signal_map, dbc=dbc))
    if bound is None:
        raise ValueError('can evaluate needs --map (DBC signals -> vehicle/speed, torque, ...)')
    cfg = load_config(config, overrides)
    if source_address is None:
        source_address = bound.map.source_address
    decoded = decode_log(log, database, bound, source_address, channel, reader=reader)
    from nodes.can.logreport import require_frames
    require_frames(decoded.log)
    max_age = max_age_s if max_age_s is not None else bound.map.max_age_s
    result, runs = evaluate_topics(decoded.topics, cfg, max_age)
    result.update(log=str(log), config=str(config), can=decoded.counts.as_dict(),
                  bad_lines=decoded.log.bad_lines, log_read=decoded.log.as_dict())
    return result, runs


def run(args):
    """Execute ``can evaluate``."""
    from nodes.common.report import dumps, table
    from nodes.can.logreport import LogReport, warn_stderr
    result, runs = evaluate_log(args.log, args.config, args.overrides, args.map, args.dbc,
                                args.channel, args.source_address, args.max_age,
                                getattr(args, 'reader', 'auto'))
    warn_stderr(LogReport.from_dict(args.log, result['log_read']))
    if args.plot:
        from nodes.common.plots import plot_runs
        plot_runs(runs, args.plot, title=f'{args.log}: CAN-measured vs estimated')
    if args.csv:
        from nodes.common.report import write_csv
        write_csv(runs[1][1], args.csv)
    if args.json:
        print(dumps(result))
        return 0
    rows = [dict(result['estimated'], vehicle='estimated (speed only)'),
            dict(result, vehicle='CAN measured')]
    if 'fuel_rate' in result:
        rows.append(dict(result, **result['fuel_rate'], vehicle='CAN fuel rate'))
    print(table(rows))
    coverage = ', '.join(f'{k} {v:.0%}' for k, v in result['coverage'].items()) or 'none'
    print(f"measured coverage: {coverage}; {result['can']['frames']} frames, "
          f"{result['can']['decoded_frames']} decoded")
    if args.plot:
        print(f'plot: {args.plot}')
    return 0
