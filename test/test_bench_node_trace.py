"""The latency benchmark's per-sample breakdown (``bench/node_trace.py``) on a known trace.

Two samples whose every stamp is written down by hand: each phase the breakdown reports must
be the difference of the right two stamps, matched to the right sample by its header stamp,
with a timer that ran inside the second sample's path counted against it.
"""
from pathlib import Path
import sys

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'bench'))
import node_trace  # noqa: E402

US = 1000          # ns


def _trace():
    base = [0, 10_000 * US]             # the two samples' send stamps (system clock, ns)
    tr = {k: [] for k in ('wait_ret', 'cb_rx', 'cb_in', 'cb_out', 'cb_stamp', 'step_in',
                          'step_out', 'step_cb', 'pub_t', 'pub_cb', 'timer_in', 'timer_out',
                          'gc_start', 'gc_stop')}
    for i, t0 in enumerate(base):
        slow = 400 * US if i == 1 else 0          # the second one waits for a timer
        tr['cb_rx'].append(t0 + 300 * US)
        tr['wait_ret'] += [t0 + 350 * US + slow, t0 + 900 * US + slow]   # + the guard wait
        tr['cb_in'].append(t0 + 400 * US + slow)
        tr['step_in'].append(t0 + 420 * US + slow)
        tr['step_out'].append(t0 + 470 * US + slow)
        tr['step_cb'].append(i + 1)                # callbacks are counted from 1 on entry
        tr['pub_t'] += [t0 + 500 * US + slow, t0 + 520 * US + slow]
        tr['pub_cb'] += [i + 1, i + 1]
        tr['cb_out'].append(t0 + 530 * US + slow)
        tr['cb_stamp'].append(7_000_000_000 + i * 10_000_000)
    tr['timer_in'].append(base[1] + 320 * US)
    tr['timer_out'].append(base[1] + 720 * US)
    return {k: np.asarray(v, dtype=np.int64) for k, v in tr.items()}, np.array(base)


def test_phases_of_each_sample_are_the_right_differences():
    tr, sent = _trace()
    stamps = np.array([7_000_000_000 + i * 10_000_000 for i in range(2)])
    slow = np.array([0, 400]) * US
    first = (sent + 500 * US + slow, sent + 600 * US + slow)      # (source, received)
    last = (sent + 520 * US + slow, sent + 640 * US + slow)
    res = node_trace.breakdown(tr, sent, stamps, first, last)
    assert res['sample'].tolist() == [0, 1]
    expect = {'input_hop': [300, 300], 'wake': [50, 450], 'dispatch': [50, 50],
              'callback': [130, 130], 'to_step': [20, 20], 'step': [50, 50],
              'publishes': [2, 2], 'to_first_publish': [100, 100],
              'to_last_publish': [120, 120], 'node_first': [200, 600],
              'node_last': [220, 620], 'first_latency': [600, 1000],
              'first_out_hop': [100, 100], 'last_latency': [640, 1040],
              'last_out_hop': [120, 120], 'timer_overlap': [0, 400], 'gc_overlap': [0, 0]}
    for key, want in expect.items():
        assert res[key].tolist() == pytest.approx(want), key


def test_tail_picks_the_slowest_samples():
    tr, sent = _trace()
    stamps = np.array([7_000_000_000 + i * 10_000_000 for i in range(2)])
    slow = np.array([0, 400]) * US
    res = node_trace.breakdown(tr, sent, stamps, (sent + 500 * US + slow,
                                                  sent + 600 * US + slow))
    summary, idx = node_trace.tail(res, 'first_latency', frac=0.5)
    assert idx.tolist() == [1]
    med_all, med_slow, _ = summary['wake']
    assert (med_all, med_slow) == (pytest.approx(250), pytest.approx(450))
    # a callback whose stamp matches no sample sent is left out, not misattributed
    tr['cb_stamp'] = np.array([7_000_000_000, 1], dtype=np.int64)
    assert node_trace.breakdown(tr, sent, stamps)['sample'].tolist() == [0]


def test_driver_stats_attribute_a_stall_to_the_driver():
    """A publish held 300 ms and the slots it made late are the driver's, counted as such."""
    import bench_node_latency as bnl
    publish = np.full(100, 200 * US, dtype=np.int64)
    late = np.zeros(100, dtype=np.int64)
    publish[5] = 300_000 * US                    # the driver's publish of sample 5 held
    late[6:36] = np.arange(30)[::-1] * 10_000 * US + 100 * US   # the slots after it, late
    s = bnl.driver_stats(publish, late)
    assert s['driver_publish_max_us'] == 300_000 and s['driver_publish_max_sample'] == 5
    assert s['driver_publish_median_us'] == 200
    assert s['driver_late_max_us'] == 290_100
    assert s['driver_stalls'] == 1 + 29          # > 5 ms: the publish and 29 late slots


@pytest.mark.ros
def test_node_split_runs_the_node_own_path():
    """bench/node_split.py publishes byte for byte what the node's speed callback does."""
    pytest.importorskip('rclpy')
    import node_split
    assert node_split.check_same_outputs('bev_compact')


@pytest.mark.ros
def test_node_split_times_every_piece_in_its_three_modes():
    """node_split.run: cold, evicted and hot medians of every piece, positive, nesting."""
    pytest.importorskip('rclpy')
    import node_split
    r = node_split.run('icev_compact', 30, 0.001, warm=5, evict_mib=4)
    for mode in ('cold', 'evict', 'hot'):
        med = r[mode]
        assert r[mode + '_samples'] == 27
        assert all(med[p] > 0 for p in node_split.PIECES if p != 'battery_point')
        assert med['entry_to_first_publish'] < med['entry_to_last_publish'] < med['whole']
    assert 'evict' not in node_split.run('icev_compact', 10, 0.0, warm=5, evict_mib=0)
