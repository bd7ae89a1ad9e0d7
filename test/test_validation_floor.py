"""The floor of the EPA gasoline validation (nodes.validation.floor, ``validate epa --floor``).

Hand calculations on small hand-made lists: the minimal summed |error| of one prediction
for a group of twins, the share of it per member, the inertia of the trace driven moved to
the measured side, the test-retest scatter of repeated tests (other-mode pairs apart,
duplicate listings of one test kept once), the twin signature on rows of the shipped list,
and the command end to end.
"""
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from nodes.cli.main import main
from nodes.validation import epa, floor, rawlist
from test_validation_rawlist import _test, _write, HEADER

ROOT = Path(__file__).resolve().parents[1]


def _rec(split, **cycles):
    """A validation record: cycles as name=(predicted, measured) [mpg]."""
    r = {'split': split, 'class': 'Car', 'group': 'automatic (A, SA)'}
    for c, (p, m) in cycles.items():
        r[f'{c}_pred'], r[f'{c}_meas'], r[f'{c}_err'] = p, m, p / m - 1.0
    return r


def test_group_floor_by_hand_and_a_lower_bound_of_any_prediction():
    assert floor.group_floor([20.0, 25.0]) == pytest.approx(5.0 / 25.0)     # (b - a)/b
    # three: p = 25 gives 5/20 + 0 + 5/30, the smallest of the three kinks
    assert floor.group_floor([30.0, 20.0, 25.0]) == pytest.approx(0.25 + 1.0 / 6.0)
    m = np.array([18.0, 21.0, 22.5, 30.0])
    best = floor.group_floor(m)
    grid = np.linspace(10.0, 40.0, 3001)
    sums = [np.abs(p / m - 1.0).sum() for p in grid]
    assert min(sums) >= best - 1e-12 and min(sums) == pytest.approx(best, abs=1e-3)
    assert floor.group_floor([27.0]) == 0.0
    for bad in ([20.0, 0.0], [20.0, math.nan], []):
        with pytest.raises(ValueError):
            floor.group_floor(bad)


def test_floor_records_share_decompose_and_move_the_driven_inertia():
    recs = [_rec('training', udds=(22.0, 20.0), hwfet=(30.0, 30.0)),
            _rec('held-out', udds=(22.0, 25.0), hwfet=(30.0, 30.0)),
            _rec('held-out', udds=(22.0, 22.0), hwfet=(33.0, 30.0))]      # no twin
    out = floor.floor_records(recs, [[0, 1]])
    # city: 0.2 for the pair, 0.1 each; highway 0: mean of both cycles 0.05
    assert [r['floor'] for r in out] == pytest.approx([0.05, 0.05, 0.0])
    assert [r['twin_group'] for r in out] == [0, 0, -1]
    mean = 0.5 * (22.0 / 20.0 + 22.0 / 25.0) - 1.0
    assert out[0]['udds_group_err'] == pytest.approx(mean)
    assert out[1]['udds_spread_err'] == pytest.approx(22.0 / 25.0 - 1.0 - mean)
    assert out[2]['udds_group_err'] == out[2]['udds_err'] and out[2]['udds_spread_err'] == 0
    # the floor of a set: the mean of the shares; the errors themselves are unchanged
    assert np.mean([r['floor'] for r in out]) == pytest.approx(0.1 / 3.0)
    assert all(o['udds_err'] == r['udds_err'] for o, r in zip(out, recs))
    # the second twin's trace had 2 % more inertia: predicted 2 % less; its measurement
    # moves to the reference's trace, m* = 25 · 22 / 21.56, and the floor with it
    recs[1] = _rec('held-out', udds=(22.0 / 1.02, 25.0), hwfet=(30.0, 30.0))
    star = 25.0 * 1.02
    out = floor.floor_records(recs, [[0, 1]])
    assert out[0]['floor'] == pytest.approx(0.5 * (star - 20.0) / star / 2.0)
    # |e_a| + |e_b| >= the group's floor for the model's own errors
    assert abs(out[0]['udds_err']) + abs(out[1]['udds_err']) >= 2 * 2 * out[0]['floor'] - 1e-12


def _repeat(vid, test, fe='', bag2='', bag3='', number=''):
    r = dict.fromkeys(rawlist.REPEAT_KEY, '1')
    r.update(test_vehicle_id=vid, test=test, fe_mpg=fe, bag2_mpg=bag2, bag3_mpg=bag3,
             test_number=number)
    return r


def test_retest_scatter_by_hand_other_modes_apart():
    repeats = [_repeat('A', 'HWY', '30.0'), _repeat('A', 'HWY', '30.6'),
               _repeat('B', 'HWY', '40.0'), _repeat('B', 'HWY', '50.0'),   # another mode
               _repeat('A', 'FTP', '', '20.0', '24.0'), _repeat('A', 'FTP', '', '21.0', '24.0')]
    rows = [dict(repeats[0]), dict(repeats[2]), dict(repeats[0], test_vehicle_id='C')]
    s = floor.retest_scatter(repeats, rows)
    d = math.log(30.6 / 30.0)
    h = s['hwfet']
    assert (h['pairs'], h['mode_pairs'], h['repeated']) == (1, 1, 2)
    assert h['mean_abs_d'] == pytest.approx(d)
    assert h['sigma'] == pytest.approx(d * math.sqrt(math.pi) / 2.0)
    # A and B averaged two tests, C one: s √(2/(π n))
    per = [h['sigma'] * math.sqrt(2.0 / (math.pi * n)) for n in (2, 2, 1)]
    assert h['perfect'] == pytest.approx(np.mean(per))
    d1, d2 = epa.bag_distances()
    hot = [(d1 + d2) / (d1 / 24.0 + d2 / b2) for b2 in (20.0, 21.0)]
    assert floor.hot_udds_mpg(20.0, 24.0) == pytest.approx(hot[0])
    assert s['udds']['mean_abs_d'] == pytest.approx(math.log(hot[1] / hot[0]))
    assert s['udds']['repeated'] == 1
    assert s['both'] == pytest.approx(0.5 * (s['udds']['perfect'] + h['perfect']))


def test_repeats_of_a_raw_list_keep_a_test_listed_twice_once(tmp_path):
    header = HEADER + ['Test Number']
    tests = [dict(_test('Sedan', 'A1', 'FTP', 30, ('28', '30', '33')), **{'Test Number': 'T1'}),
             dict(_test('Sedan', 'A1', 'FTP', 30, ('28', '29', '32')), **{'Test Number': 'T2'}),
             # the same test listed again for another version: one test
             dict(_test('Sedan', 'A1', 'FTP', 30, ('28', '29', '32')), **{'Test Number': 'T2'}),
             dict(_test('Sedan', 'A1', 'HWY', 45), **{'Test Number': 'T3'}),
             dict(_test('Coupe', 'B1', 'FTP', 30, ('28', '30', '33')), **{'Test Number': 'T4'}),
             dict(_test('Coupe', 'B1', 'HWY', 40), **{'Test Number': 'T5'}),
             dict(_test('Coupe', 'B1', 'HWY', 40), **{'Test Number': 'T5'})]
    sel = rawlist.gasoline_subset(_write(tmp_path / 'RAW.csv', tests, header))
    assert [r['model'] for r in sel.rows] == ['Coupe', 'Sedan']
    assert [len(t['FTP']) for t in sel.tests] == [1, 3]          # the filter averages all
    assert float(sel.rows[1]['ftp_bag2_mpg']) == pytest.approx(3 / (1 / 30 + 2 / 29), abs=1e-4)
    rows = rawlist.repeat_rows(sel)
    assert [(r['test_vehicle_id'], r['test'], r['test_number'], r['bag2_mpg']) for r in rows] \
        == [('A1', 'FTP', 'T1', '30'), ('A1', 'FTP', 'T2', '29')]
    # a list without test numbers: every row is a test
    plain = rawlist.gasoline_subset(_write(tmp_path / 'PLAIN.csv', tests))
    assert len(rawlist.repeat_rows(plain)) == 3 + 2


def test_twin_signature_on_rows_of_the_shipped_list():
    table = epa.spec_table()
    base = dict(epa.load_rows()[0])
    twin = dict(base, test_vehicle_id='OTHER', configuration='9', ftp_iwr_pct='3.0')
    heavier = dict(base, etw_lb=str(float(base['etw_lb']) * 1.03))
    other_gears = dict(base, gears=str(int(base['gears']) - 1))
    sigs = [floor.signature(r, table) for r in (base, twin, heavier, other_gears)]
    assert floor.twin_groups(sigs, 0.0) == [[0, 1]]
    assert floor.twin_groups(sigs, 0.05) == [[0, 1, 2]]
    assert floor.twin_groups(sigs, 0.02) == [[0, 1]]
    # identical inputs: identical predictions on the target trace, not on the trace driven
    assert floor.check_twins([base, twin], [[0, 1]], table) == 0.0
    assert epa.predict(base, specs=table)['udds'] != epa.predict(twin, specs=table)['udds']


def test_shipped_repeats_belong_to_the_shipped_subset():
    rows = epa.load_rows()
    keys = {tuple(r[k] for k in rawlist.REPEAT_KEY) for r in rows}
    repeats = floor.load_repeats()
    assert repeats and all(tuple(r[k] for k in rawlist.REPEAT_KEY) in keys for r in repeats)
    numbers = [(r['test_number'], r['test']) for r in repeats]
    assert len(numbers) == len(set(numbers))                     # distinct tests only
    with open(ROOT / 'config' / 'validation' / 'epa_2022_gasoline_repeats.csv') as fh:
        assert next(csv.reader(fh)) == rawlist.REPEAT_COLUMNS


def test_validate_epa_floor_cli(capsys):
    assert main(['validate', 'epa', '--floor', '--limit', '40', '--json']) == 0
    s = json.loads(capsys.readouterr().out)['floor']
    assert s['twin_check'] == 0.0
    assert 0.005 < s['perfect_model_mean_abs'] < 0.03
    assert s['exact twins']['floor_all'] <= s['near-twins (5 %)']['floor_all'] + 1e-12
    assert main(['validate', 'epa', '--floor', '--limit', '40']) == 0
    out = capsys.readouterr().out
    assert 'a perfect model' in out and '| near-twins (5 %) |' in out


def test_heldout_linear_correction_removes_a_linear_error_out_of_sample():
    from nodes.validation.report import FEATURE_NAMES, feature_columns
    rows = epa.load_rows()[:60]
    table = epa.spec_table()
    disp = feature_columns(rows, table)[FEATURE_NAMES.index('displacement')]
    recs = [_rec('training' if i % 2 == 0 else 'held-out',
                 udds=(30.0 * (1.01 + 0.03 * d), 30.0), hwfet=(40.0 * (0.98 - 0.02 * d), 40.0))
            for i, d in enumerate(disp)]
    before, after = floor.heldout_linear_correction(rows, recs, table)
    held = [r for r in recs if r['split'] == 'held-out']
    assert before == pytest.approx(floor.mean_abs(held, 'err'))
    assert after < 1e-6 < before
    # the constant alone leaves the displacement part; the first column chosen is it
    steps = floor.forward_selection(rows, recs, table, steps=1)
    assert steps[0][0] == 'constant' and steps[0][1] > 0.005
    assert steps[1][0] == 'displacement' and steps[1][1] < 1e-6


def test_the_model_is_never_below_the_floor_of_its_own_groups():
    rows = epa.load_rows()[:240]
    table = epa.spec_table()
    from nodes.validation import report
    recs = report.epa_records(rows, siblings=epa.load_rows())
    sigs = [floor.signature(r, table) for r in rows]
    for tol in (0.0, 0.05, 0.2):
        groups = floor.twin_groups(sigs, tol)
        assert groups or tol == 0.0
        out = floor.floor_records(recs, groups)
        for g in groups:
            model = sum(abs(recs[i][f'{c}_err']) for i in g for c in floor.CYCLES)
            assert model >= 2 * sum(out[i]['floor'] for i in g) - 1e-12
            # every member of a near-twin group is within the tolerance of every other
            for i in g:
                for j in g:
                    assert sigs[i][0] == sigs[j][0]
                    assert all(abs(a - b) <= tol * max(abs(a), abs(b)) + 1e-12
                               for a, b in zip(sigs[i][1], sigs[j][1]))


def test_dyno_cycle_runs_split_by_hand_and_the_shipped_repeats():
    from nodes.validation import dyno
    one = np.concatenate(([0.0] * 3, np.linspace(0, 20, 50), [20.0] * 50,
                          np.linspace(20, 0, 50), [0.0] * 3))
    v = np.concatenate((one, [0.0] * 20, one))           # a cycle, a stop, the cycle again
    t = np.arange(len(v), dtype=float)
    parts = dyno.cycle_parts('61811013', t, v)
    assert [label for label, _ in parts] == ['HWFET, first', 'HWFET, second']
    first, second = (m for _, m in parts)
    assert not (first & second).any() and (first | second).all()
    d = 0.5 * (v[1:] + v[:-1])
    assert np.sum(d[first]) == pytest.approx(np.sum(d[second]))
    with pytest.raises(ValueError):
        dyno.cycle_parts('61811013', t[:len(one)], one)   # one run only: no middle stop
    spec = dyno.compare(overrides=dyno.SPEC_SHEET)
    runs = dyno.repeat_parts(spec)
    whole = next(r for r in spec if r['test'] == '61811012')
    alone = next(p for p in runs if p['test'] == '61811012')
    assert alone['error'] == pytest.approx(whole['error'])  # one run, no cold start: the test
    assert all(11.5 < p['km'] < 17.0 for p in runs)
    spread = dyno.repeat_spread(runs)
    assert set(spread) == {'hot UDDS', 'HWFET', 'US06'}
    # the measured test-retest (data, not model): the hot UDDS alone 2.4 % below the FTP's
    assert spread['hot UDDS'][0] == pytest.approx(-0.0242, abs=5e-4)
    assert spread['HWFET'][0] == pytest.approx(-0.0181, abs=5e-4)


def test_floor_of_a_hand_made_list_end_to_end(tmp_path, capsys):
    """Two spec twins (different test vehicles, identical columns) and a repeated vehicle."""
    raw = [_test('Sedan', 'A1', 'FTP', 30, ('28', '30', '33')),
           _test('Sedan', 'A1', 'HWY', 45),
           _test('Sedan', 'B1', 'FTP', 29, ('28', '27', '31')),      # its twin, other results
           _test('Sedan', 'B1', 'HWY', 42),
           _test('Wagon', 'C1', 'FTP', 25, ('24', '25', '28'), etw='4250'),
           _test('Wagon', 'C1', 'FTP', 25, ('24', '25.5', '28.4'), etw='4250'),   # a repeat
           _test('Wagon', 'C1', 'HWY', 36, etw='4250')]
    path = _write(tmp_path / 'RAW.csv', raw)
    assert main(['validate', 'epa', '--list', str(path), '--floor', '--json']) == 0
    s = json.loads(capsys.readouterr().out)['floor']
    a, b = floor.hot_udds_mpg(30.0, 33.0), floor.hot_udds_mpg(27.0, 31.0)
    pair = (a - b) / a + (45.0 - 42.0) / 45.0          # city and highway, one prediction each
    ex = s['exact twins']
    assert (ex['groups'], ex['vehicles']) == (1, 2)
    # shared by the two twins, over two cycles, mean over the three vehicles
    assert ex['floor_all'] == pytest.approx(pair / 4.0 * 2.0 / 3.0)
    assert ex['twins_floor'] == pytest.approx(pair / 4.0)
    assert s['twin_check'] == 0.0
    # the repeat: one pair of distinct FTP tests, its hot UDDS values as the filter's bags
    c1, c2 = floor.hot_udds_mpg(25.0, 28.0), floor.hot_udds_mpg(25.5, 28.4)
    sc = s['scatter']['udds']
    assert (sc['pairs'], sc['mode_pairs'], sc['repeated']) == (1, 0, 1)
    assert sc['mean_abs_d'] == pytest.approx(math.log(c2 / c1))
    assert s['scatter']['hwfet']['pairs'] == 0
