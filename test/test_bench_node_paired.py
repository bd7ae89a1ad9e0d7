"""The latency benchmark's paired comparison (``--paired``) on rows written down by hand.

Each node case runs between two relay runs; it must be compared with exactly those two
(not the round's first or last relay, not one of another rate), their mean and spread must
be the arithmetic of their p99s, and a stall of the driver in the case or in either of its
relays must leave the case out of the "within 0.5 ms" count. No rclpy: the rows are dicts
as ``run_case`` returns them.
"""
import math
from pathlib import Path
import sys

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
import bench_node_latency as bnl  # noqa: E402
from helpers import latency_row as _row  # noqa: E402


def _rows():
    """relay, bev, relay, icev, relay | relay(1 kHz) ... in run order; round 1 repeats."""
    return [
        _row('relay', 1000, 0),
        _row('bev_compact', 1700, 1, last=2100),
        _row('relay', 1400, 2),
        _row('icev_compact', 2100, 3),
        _row('relay', 1800, 4),
        _row('bev_compact', 2300, 5, rnd=1, last=2600, stalls=2),   # the driver stalled
        _row('relay', 2000, 6, rnd=1),
        _row('icev_compact', 2000, 7, rnd=1),
        _row('relay', 1300, 8, rnd=1, stalls=1),     # ... in the relay after this case
        _row('relay', 900, 9, rate=1000.0),
        _row('icev_compact', 1000, 10, rate=1000.0),
        # no relay at 1 kHz after it: unpaired
        _row('icev_compact', 5000, 11, rnd=1, rate=100.0),
        _row('relay', 700, 12, rnd=1, rate=1000.0),   # another rate: not its relay
    ]


def test_each_case_takes_the_relays_right_before_and_after_it():
    pairs = bnl.paired_ratios(_rows())
    assert [p['seq'] for p in pairs] == [1, 3, 5, 7, 10, 11]
    adj = [(p['relay_before_seq'], p['relay_after_seq']) for p in pairs]
    assert adj == [(0, 2), (2, 4), (4, 6), (6, 8), (9, None), (None, None)]
    b, i = pairs[0], pairs[1]
    assert (b['relay_before_p99_us'], b['relay_after_p99_us']) == (1000, 1400)
    assert b['relay_mean_p99_us'] == pytest.approx(1200)
    assert b['relay_spread_us'] == pytest.approx(400)
    assert b['p99_minus_relay_mean_us'] == pytest.approx(500)     # 1700 - 1200
    assert b['last_p99_minus_relay_mean_us'] == pytest.approx(900)
    assert i['relay_mean_p99_us'] == pytest.approx(1600)          # (1400 + 1800) / 2
    assert i['p99_minus_relay_mean_us'] == pytest.approx(500)
    assert math.isnan(i['last_p99_minus_relay_mean_us'])         # no last topic
    r1 = pairs[3]
    assert r1['relay_mean_p99_us'] == pytest.approx(1650)         # (2000 + 1300) / 2
    assert r1['relay_spread_us'] == pytest.approx(700)


def test_run_order_is_seq_not_list_order():
    rows = _rows()
    pairs = bnl.paired_ratios(list(reversed(rows)))
    assert [p['relay_mean_p99_us'] for p in pairs[:2]] == pytest.approx([1200, 1600])


def test_stalls_and_missing_relays_are_not_judged():
    pairs = {p['seq']: p for p in bnl.paired_ratios(_rows())}
    assert pairs[1]['clean'] and pairs[3]['clean']
    assert pairs[1]['within'] and pairs[1]['last_within'] is False   # 0.5 ms is within
    assert not pairs[5]['clean'] and not pairs[5]['within']       # its own driver stalled
    assert pairs[7]['p99_minus_relay_mean_us'] == pytest.approx(350)
    assert not pairs[7]['clean'] and not pairs[7]['within']       # its relay's driver stalled
    assert pairs[7]['relay_stalls'] == [0, 1]
    for seq in (10, 11):
        assert not pairs[seq]['paired'] and not pairs[seq]['clean']
        assert math.isnan(pairs[seq]['p99_minus_relay_mean_us'])


def test_summary_counts_within_over_clean_rounds_only():
    rows = _rows()[:9] + [_row('bev_compact', 1800, 9, rnd=2, last=1900),
                          _row('relay', 1100, 10, rnd=2)]
    # round 2's bev: before = seq 8 (1300), after = 1100 -> mean 1200, +600: not within
    summary = {s['config']: s for s in bnl.paired_summary(bnl.paired_ratios(rows))}
    bev, icev = summary['bev_compact'], summary['icev_compact']
    assert (bev['rounds'], bev['clean'], bev['stalled'], bev['unpaired']) == (3, 1, 2, 0)
    assert bev['p99_minus_relay_mean_us'] == pytest.approx([500, 400, 600])
    assert bev['last_p99_minus_relay_mean_us'] == pytest.approx([900, 700, 700])
    assert bev['relay_spread_us'] == pytest.approx([400, 200, 200])
    assert (bev['within'], bev['last_within']) == (1, 0)
    assert (icev['rounds'], icev['clean'], icev['within']) == (2, 1, 1)
    assert icev['last_within'] is None                             # no last topic
    text = bnl.paired_table(bnl.paired_ratios(rows), list(summary.values()))
    assert '| bev_compact | single | 100 | 3 (1) | 0 | +500, +400, +600 |' in text


def test_summary_keeps_rates_apart_and_counts_unpaired():
    summary = bnl.paired_summary(bnl.paired_ratios(_rows()))
    keys = [(s['config'], s['rate_hz']) for s in summary]
    assert keys == [('bev_compact', 100.0), ('icev_compact', 100.0),
                    ('icev_compact', 1000.0)]
    icev100 = summary[1]
    assert (icev100['rounds'], icev100['clean'], icev100['stalled'],
            icev100['unpaired']) == (3, 1, 1, 1)
    assert summary[2]['unpaired'] == 1 and summary[2]['within'] == 0


def test_plan_puts_a_relay_right_before_and_after_every_case():
    plan = bnl.case_plan(['relay', 'before:icev_compact', 'icev_compact', 'ebike'],
                         [100.0, 1000.0], ['single'], True, 2, True)
    cases = [(c, rate, rel) for _, c, rate, rel, _ in plan]
    for j, (c, rate, rel) in enumerate(cases):
        if c != 'relay':       # the same rate and input QoS on both sides
            assert cases[j - 1] == ('relay', rate, rel) == cases[j + 1]
    nodes = [x for x in plan if x[1] != 'relay']
    # 3 configs x (100 Hz best effort + 1 kHz best effort and reliable) x 2 rounds
    assert len(nodes) == 3 * 3 * 2
    assert sorted(set(nodes)) == sorted(nodes)
    assert all(ex == 'single' for _, c, _, _, ex in plan if c == 'relay')
    # shared relays: n + 1 per block of 3 cases; blocks per round: 100 Hz, 1 kHz best
    # effort, 1 kHz reliable
    assert len(plan) - len(nodes) == 2 * 3 * (3 + 1)
    assert plan[0][1] == 'relay' and plan[-1][1] == 'relay'
    # pairing the plan's rows picks, for every case, the plan's neighbours
    rows = [_row(c, 1000 + seq, seq, rnd, rate) for seq, (rnd, c, rate, rel, _) in
            enumerate(plan)]
    for row, (_, _, _, rel, _) in zip(rows, plan):
        row['input_reliability'] = 'reliable' if rel else 'best_effort (default)'
    pairs = bnl.paired_ratios(rows)
    assert len(pairs) == len(nodes) and all(p['paired'] for p in pairs)
    assert all(p['relay_before_seq'] == p['seq'] - 1 and p['relay_after_seq'] == p['seq'] + 1
               for p in pairs)
    assert all(p['p99_minus_relay_mean_us'] == pytest.approx(0) for p in pairs)


def test_unpaired_plan_is_the_old_order():
    plan = bnl.case_plan(['relay', 'icev_compact'], [100.0, 1000.0], ['single', 'events'],
                         True, 1, False)
    assert plan == [(0, 'relay', 100.0, False, 'single'), (0, 'relay', 1000.0, False, 'single'),
                    (0, 'relay', 1000.0, True, 'single'),
                    (0, 'icev_compact', 100.0, False, 'single'),
                    (0, 'icev_compact', 100.0, False, 'events'),
                    (0, 'icev_compact', 1000.0, False, 'single'),
                    (0, 'icev_compact', 1000.0, False, 'events'),
                    (0, 'icev_compact', 1000.0, True, 'single'),
                    (0, 'icev_compact', 1000.0, True, 'events')]
