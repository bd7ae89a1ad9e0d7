"""The latency benchmark's like-for-like relay (``relay:NAME``) and its last-topic split.

``relay:NAME`` publishes the outputs of node NAME without physics; a node case must be
compared with the peer of its own name (first topic with first, last with last), paired
rounds must put that peer right before and after the case, and :func:`last_split` must
break the last topic's latency into parts that add up. No rclpy: rows and stamps are
written down by hand.
"""
import math
from pathlib import Path
import sys

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
import bench_node_latency as bnl  # noqa: E402
from helpers import latency_row as _row  # noqa: E402


def test_relay_of_a_node_is_a_relay_and_matches_like_the_relay():
    assert bnl.is_relay('relay') and bnl.is_relay('relay:bev_compact')
    assert not bnl.is_relay('bev_compact') and not bnl.is_relay('stub:relay')
    t, v = bnl.speed_profile(5, 100.0)
    assert bnl.expected_index('relay:bev_compact', t, v) == bnl.expected_index('relay', t, v)


def test_unpaired_ratios_take_the_peer_of_the_same_name_round_and_rate():
    rows = [_row('relay', 1000), _row('relay:bev_compact', 1200, last=1500),
            _row('bev_compact', 1300, last=1700),
            _row('relay:ebike', 900, last=2000), _row('ebike', 1400, last=2100),
            _row('relay', 800, rnd=1), _row('bev_compact', 1100, rnd=1, last=1300),
            _row('relay:bev_compact', 5000, last=5000, rate=1000.0)]
    rat = {(r['round'], r['config']): r for r in bnl.ratios(rows)}
    bev = rat[(0, 'bev_compact')]
    assert bev['p99_minus_relay_us'] == pytest.approx(300)          # vs the 1-topic relay
    assert bev['last_p99_minus_relay_us'] == pytest.approx(700)
    assert bev['p99_minus_relay_k_us'] == pytest.approx(100)        # first vs peer's first
    assert bev['last_p99_minus_relay_k_last_us'] == pytest.approx(200)   # last vs last
    assert rat[(0, 'ebike')]['last_p99_minus_relay_k_last_us'] == pytest.approx(100)
    # the peer itself: against the 1-topic relay, no peer of its own
    peer = rat[(0, 'relay:bev_compact')]
    assert peer['last_p99_minus_relay_us'] == pytest.approx(500)
    assert math.isnan(peer['p99_minus_relay_k_us'])
    # round 1 ran no peer (the 1 kHz one is another rate): NaN, not round 0's
    assert math.isnan(rat[(1, 'bev_compact')]['p99_minus_relay_k_us'])
    assert rat[(1, 'bev_compact')]['p99_minus_relay_us'] == pytest.approx(300)
    text = bnl.ratio_table(bnl.ratios(rows))
    assert '| 0 | bev_compact (relay:bev_compact: +100 / last +200) |' in text


def test_paired_plan_with_node_peers_puts_each_nodes_own_relay_around_it():
    plan = bnl.case_plan(['bev_compact', 'before:ebike', 'ebike'], [100.0], ['single'],
                         False, 2, True, peer='node')
    names = [c for _, c, _, _, _ in plan]
    for j, c in enumerate(names):
        if not bnl.is_relay(c):
            peer = 'relay:' + c.split(':')[-1]
            assert names[j - 1] == peer == names[j + 1]
    assert 'relay' not in names
    # before:ebike and ebike share the relay between them; bev's are its own
    assert names[:7] == ['relay:bev_compact', 'bev_compact', 'relay:bev_compact',
                         'relay:ebike', 'before:ebike', 'relay:ebike', 'ebike']
    with pytest.raises(ValueError):
        bnl.case_plan(['bev_compact'], [100.0], ['single'], False, 1, True, peer='both')


def test_paired_ratios_compare_last_with_the_peers_last():
    rows = [_row('relay:bev_compact', 1000, 0, last=1400),
            _row('bev_compact', 1300, 1, last=1900),
            _row('relay:bev_compact', 1200, 2, last=1600),
            _row('relay', 900, 3),                       # not bev's peer after ebike
            _row('ebike', 1000, 4, last=1500),
            _row('relay:bev_compact', 900, 5, last=900)]  # another node's peer: not ebike's
    pairs = {p['seq']: p for p in bnl.paired_ratios(rows)}
    b = pairs[1]
    assert b['paired'] and b['peer'] == 'relay:bev_compact'
    assert b['p99_minus_relay_mean_us'] == pytest.approx(200)       # 1300 - 1100
    assert b['relay_last_mean_p99_us'] == pytest.approx(1500)
    assert b['last_p99_minus_relay_mean_us'] == pytest.approx(400)  # 1900 - 1500
    assert b['within'] and b['last_within']
    e = pairs[4]
    assert not e['paired'] and e['relay_after_seq'] is None and e['relay_before_seq'] == 3
    summary = bnl.paired_summary(list(pairs.values()))
    assert summary[0]['peer'] == 'relay:bev_compact'


def test_last_split_parts_add_up_and_the_tail_is_the_slowest_samples():
    n = 200
    sent = np.arange(n, dtype=float) * 1e7 + 1e18
    to_pub = np.full(n, 300e3)
    gap = np.full(n, 20e3)
    hop1, hop2 = np.full(n, 100e3), np.full(n, 50e3)
    hop2[[17, 101]] = 2000e3                          # two late deliveries of the last topic
    fs = sent + to_pub
    fr, ls = fs + hop1, fs + gap
    lr = ls + hop2
    fs[0] = fr[0] = ls[0] = lr[0] = np.nan           # sample 0 has no output
    ls[5] = lr[5] = np.nan                           # last topic of sample 5 not matched
    sp = bnl.last_split(sent, (fs, fr), (ls, lr), frac=0.01)
    assert sp['samples'] == n - 2
    assert sp['to_first_publish']['median_us'] == pytest.approx(300, abs=1)
    assert sp['publish_gap']['median_us'] == pytest.approx(20, abs=1)
    assert sp['first_hop']['median_us'] == pytest.approx(100, abs=1)
    assert sp['last_hop']['median_us'] == pytest.approx(50, abs=1)
    assert sp['receive_gap']['median_us'] == pytest.approx(-30, abs=1)
    # the slowest 1 % (2 samples) are the two late ones: their last hop is the tail
    assert sp['last_hop']['slow_mean_us'] == pytest.approx(2000, abs=1)
    assert sp['first_hop']['slow_mean_us'] == pytest.approx(100, abs=1)
    assert sp['last_latency']['slow_mean_us'] == pytest.approx(
        sp['to_first_publish']['slow_mean_us'] + sp['publish_gap']['slow_mean_us'] +
        sp['last_hop']['slow_mean_us'], abs=1)
    text = bnl.split_table([{'config': 'bev_compact', 'round': 0, 'last_split': sp}])
    assert '| bev_compact | 0 | 198 | 300 / 300 / 300 | 20 / 20 / 20 |' in text


def test_last_split_without_common_samples_is_empty():
    nan = np.full(3, np.nan)
    sp = bnl.last_split(np.zeros(3), (nan, nan), (nan, nan))
    assert sp['samples'] == 0 and 'last_hop' not in sp
    assert bnl.split_table([{'config': 'x', 'last_split': sp}]).count('\n') == 1


def test_simultaneous_stats_use_only_the_samples_all_topics_matched():
    n = 101
    sent = np.arange(n, dtype=float) * 1e7 + 1e12    # exact in float64 (1e18 is not)
    base = np.linspace(500e3, 1500e3, n)              # 0.5 ... 1.5 ms, the same for both
    node_first, peer_first = sent + base, sent + base
    node_last, peer_last = node_first + 300e3, peer_first + 100e3
    node_first[0] = np.nan                            # no output for sample 0
    peer_last[50] = np.nan                            # one lost on the relay's last topic
    node_last[3] = sent[3] + 90e6                     # a 90 ms outlier, kept
    sm = bnl.simultaneous_stats(sent, node_first, node_last, peer_first, peer_last)
    assert sm['samples'] == n - 2
    keep = np.ones(n, dtype=bool)
    keep[[0, 50]] = False
    nf = base[keep] / 1e3
    assert sm['node_first']['p99_us'] == pytest.approx(np.percentile(nf, 99))
    assert sm['first_minus_peer_first_us'] == pytest.approx(0)
    nl = (base[keep] + 300e3) / 1e3
    nl[2] = 90e3                                      # sample 3 is the third kept
    assert sm['node_last']['p99_us'] == pytest.approx(np.percentile(nl, 99))
    assert sm['last_minus_peer_last_us'] == pytest.approx(
        np.percentile(nl, 99) - np.percentile((base[keep] + 100e3) / 1e3, 99))
    assert sm['last_minus_peer_first_us'] > sm['last_minus_peer_last_us']
    assert not sm['within']                           # the outlier sits in the p99
    assert bnl.simultaneous_stats(sent, node_first, node_first, peer_first,
                                  peer_first)['within']
    text = bnl.simultaneous_table([{'config': 'sim:bev_compact', 'round': 1,
                                    'simultaneous': dict(sm, peer_started_first=True)}])
    assert '| sim:bev_compact | 1 | yes | 99 |' in text


def test_simultaneous_stats_without_last_topics_judge_the_first():
    n = 50
    sent = np.arange(n, dtype=float) * 1e7
    nan = np.full(n, np.nan)
    first = sent + 1e6
    sm = bnl.simultaneous_stats(sent, first + 600e3, nan, first, nan)
    assert sm['samples'] == n and 'node_last' not in sm
    assert sm['first_minus_peer_first_us'] == pytest.approx(600)
    assert not sm['within']
    assert bnl.simultaneous_stats(sent, first + 400e3, nan, first, nan)['within']


def test_publish_calls_per_topic_and_per_callback():
    import node_publish_calls as npc
    # two callbacks (0 and 1): wheel (slow, subscribed), fuel, battery; a diagnostics
    # publish from a timer in between is listed but not part of a callback's span
    tr = {'topics': np.array(['/energy/wheel_power', '/energy/fuel_power', '/battery/state',
                              '/diagnostics']),
          'pub_topic': np.array([0, 1, 2, 3, 0, 1, 2]),
          'pub_dur': np.array([100e3, 3e3, 20e3, 150e3, 120e3, 5e3, 30e3]),
          'pub_t': np.array([1000e3, 1004e3, 1030e3, 1500e3, 2000e3, 2010e3, 2050e3]),
          'pub_cb': np.array([0, 0, 0, 0, 1, 1, 1])}
    res = npc.publish_calls(tr)
    assert res['topics']['/energy/wheel_power'] == {
        'calls': 2, 'median_us': pytest.approx(110), 'p99_us': pytest.approx(119.8)}
    assert res['topics']['/diagnostics']['calls'] == 1
    assert res['callbacks'] == 2
    assert res['first_to_last_publish_end_median_us'] == pytest.approx(40)   # 30 and 50


def test_relay_spread_per_relay_rate_and_duration_in_run_order():
    rows = [_row('relay', 1000, 0), _row('bev_compact', 9000, 1), _row('relay', 1600, 2),
            _row('relay:bev_compact', 2000, 3), _row('relay', 1300, 4),
            _row('relay', 5000, 5, rate=1000.0)]
    for r in rows:
        r['duration_s'] = 10.0
    rows[4]['duration_s'] = 30.0                 # another duration: a group of its own
    sp = {(s['config'], s['rate_hz'], s['duration_s']): s
          for s in bnl.relay_spread(list(reversed(rows)))}
    one = sp[('relay', 100.0, 10.0)]
    assert one['p99_us'] == [1000, 1600] and one['spread_us'] == 600
    assert one['adjacent_us'] == [600] and one['adjacent_median_us'] == 600
    assert sp[('relay', 100.0, 30.0)]['runs'] == 1
    assert math.isnan(sp[('relay', 100.0, 30.0)]['adjacent_median_us'])
    assert sp[('relay:bev_compact', 100.0, 10.0)]['runs'] == 1
    assert ('bev_compact', 100.0, 10.0) not in sp and ('relay', 1000.0, 10.0) in sp


def test_lost_where_tells_a_late_start_from_a_loss_inside_the_run():
    seen = np.ones(20, dtype=bool)
    assert bnl.lost_where(seen) == {'leading': 0, 'trailing': 0, 'inside': 0, 'runs': 0}
    seen[:5] = False                   # the first samples never reached the node
    assert bnl.lost_where(seen) == {'leading': 5, 'trailing': 0, 'inside': 0, 'runs': 0}
    seen[8:10] = False                 # two stretches inside the run
    seen[12] = False
    seen[-1] = False
    assert bnl.lost_where(seen) == {'leading': 5, 'trailing': 1, 'inside': 3, 'runs': 2}
    assert bnl.lost_where(np.zeros(4, dtype=bool))['leading'] == 4


def test_match_times_waits_for_every_subscriber_and_times_each():
    class Pub:
        counts = iter([0, 0, 1, 1, 1, 2])

        def get_subscription_count(self):
            return next(self.counts, 2)
    got = bnl.match_times(Pub(), timeout_s=5.0, want=2)
    assert 0 < got[0] < got[1] < 5.0
    never = bnl.match_times(type('P', (), {'get_subscription_count': lambda self: 1})(),
                            timeout_s=0.05, want=2)
    assert never[0] >= 0 and math.isnan(never[1])
