"""What the specifications can tell (nodes.validation.information): corrections out of group.

Synthetic lists with known structure: an error carried by the inputs is removed even when
the vehicle's group is kept out; an error that is a property of the group is removed only
when the group may be seen. The family factor of other models is checked by hand.
"""
import numpy as np
import pytest

from nodes.validation import epa, information, report


def _groups(n_groups=40, per=6, seed=1):
    """Vehicles in groups: x near the group's centre, the group's own error offset."""
    rng = np.random.default_rng(seed)
    centre = rng.normal(size=(n_groups, 3))
    offset = rng.normal(scale=0.05, size=n_groups)
    g = np.repeat(np.arange(n_groups), per)
    x = centre[g] + rng.normal(scale=0.01, size=(len(g), 3))
    train = np.arange(len(g)) % 2 == 0
    return x, g, offset, train


def test_group_error_is_found_only_when_the_group_may_be_seen():
    x, g, offset, train = _groups()
    err = np.column_stack([offset[g], offset[g]])
    before, seen, n = information.neighbour_error(x, err, train, None, 1)
    assert n == int((~train).sum()) and before > 0.02
    assert seen < 1e-12                          # the neighbour is of the same group
    _, unseen, _ = information.neighbour_error(x, err, train, g, 1)
    assert unseen > 0.8 * before                 # other groups carry nothing of it
    b, a = information.leave_group_out_linear(x, err, g)
    assert a > 0.8 * b


def test_error_carried_by_the_inputs_is_found_out_of_group():
    x, g, _, train = _groups()
    err = np.column_stack([0.03 * x[:, 0], -0.02 * x[:, 1] + 0.01])
    before, after, _ = information.neighbour_error(x, err, train, g, 1)
    assert after < 0.5 * before                  # a near vehicle of another group knows it
    b, a = information.leave_group_out_linear(x, err, g)
    assert a < 1e-12 < b                         # exactly linear: recovered exactly


def test_neighbour_error_keeps_the_error_without_enough_neighbours():
    x = np.array([[0.0], [1.0], [0.1]])
    err = np.array([[0.1], [0.2], [0.3]])
    train = np.array([True, True, False])
    # the scored vehicle's group holds one of the two training vehicles: k = 2 impossible
    b, a, n = information.neighbour_error(x, err, train, ['A', 'B', 'A'], 2)
    assert n == 1 and a == pytest.approx(b) == pytest.approx(0.3)
    b, a, _ = information.neighbour_error(x, err, train, ['A', 'B', 'A'], 1)
    assert a == pytest.approx(0.1)               # only B's vehicle: 0.3 − 0.2
    b, a, _ = information.neighbour_error(x, err, train, None, 2)
    assert a == pytest.approx(0.15)              # 0.3 − mean(0.1, 0.2)
    with pytest.raises(ValueError, match='no vehicle to score'):
        information.neighbour_error(x, err, np.ones(3, bool))


def test_sibling_factor_of_other_models_by_hand():
    # family F: a training vehicle of model M1 10 % optimistic on both cycles; the held-out
    # vehicle of model M2 is as optimistic; the held-out M1 has only a sibling of its model
    err = np.array([[0.1, 0.1], [0.1, 0.1], [0.05, 0.05], [0.2, -0.1]])
    train = np.array([True, False, False, False])
    fam = ['F', 'F', 'F', 'G']
    mod = ['M1', 'M2', 'M1', 'M3']
    idx, before, after = information.sibling_factor_errors(err, train, fam, mod)
    assert idx.tolist() == [1]                   # M1 (same model) and G (no sibling) skipped
    assert before.tolist() == [[0.1, 0.1]]
    # f = 1/1.1 (fuel per distance of the sibling 1/1.1 of the model's): (1.1) f − 1 = 0
    assert np.abs(after).max() < 1e-12


def test_group_keys_levels():
    rows = [{'make': 'Toyota ', 'model': 'Camry AWD', 'displacement_l': '2.487',
             'cylinders': '4'},
            {'make': 'TOYOTA', 'model': 'CAMRY', 'displacement_l': '2.487', 'cylinders': '4'}]
    assert information.group_keys(rows, (), 'model') == [('TOYOTA', 'CAMRY')] * 2
    assert information.group_keys(rows, (), 'make') == ['TOYOTA', 'TOYOTA']
    fam = information.group_keys(rows, (), 'family')
    assert fam[0] == fam[1] == ('engine', 'TOYOTA', 2.5, 4)
    with pytest.raises(ValueError, match='allowed family, model, make'):
        information.group_keys(rows, (), 'class')


def test_information_rows_on_the_shipped_list():
    """The page's table on the real list: knowing the group is what lowers the error."""
    rows = epa.load_rows()
    table = epa.spec_table()
    res = {label: (n, b, a) for label, n, b, a in
           report.information_rows(rows, report.epa_records(rows, table), table)}
    any1 = res['nearest training vehicle, any (siblings included)']
    fam5 = res['nearest 5, other engine families only']
    sib = res['measured tests of any training sibling, same model included (W10)']
    assert any1[0] == fam5[0] == 459
    assert any1[2] < 0.9 * any1[1]               # siblings known: a large gain
    assert fam5[2] > 0.97 * fam5[1]              # out of family: none
    assert sib[2] < 0.85 * sib[1]


def test_validate_epa_cli_information(capsys):
    import json
    from nodes.cli.main import main
    assert main(['validate', 'epa', '--limit', '40', '--json', '--information']) == 0
    info = {r['correction']: r for r in json.loads(capsys.readouterr().out)['information']}
    assert info['nearest training vehicle, any (siblings included)']['scored'] == 20
    assert all(r['before'] is None or r['before'] > 0 for r in info.values())
    assert main(['validate', 'epa', '--limit', '3', '--json', '--information']) == 0
    out = json.loads(capsys.readouterr().out)           # strict JSON: nothing scored is null
    assert out['information'][-1]['scored'] == 0 and out['information'][-1]['after'] is None
    assert main(['validate', 'epa', '--limit', '1', '--information']) == 2
    assert '--information: 1 vehicle(s)' in capsys.readouterr().err


def test_geometry_columns_fill_empty_fields_and_flag_them():
    rows = epa.load_rows()[:60]
    table = epa.spec_table()
    cols = report.geometry_columns(rows, table)
    assert cols and all(len(c) == 60 and np.all(np.isfinite(c)) for c in cols)
    assert all(np.ptp(c) > 0 for c in cols)          # constant columns dropped
    # a row without a spec line: every field empty, the flags set, the values the medians
    lone = dict(rows[0], make='NOBODY')
    with_lone = report.geometry_columns(rows + [lone], table)
    assert len(with_lone) >= len(cols)
    flags = [c for c in with_lone if set(np.unique(c)) <= {0.0, 1.0}]
    assert any(c[-1] == 1.0 for c in flags)


def test_ridge_penalty_shrinks_the_correction_to_the_mean():
    x, g, offset, _ = _groups()
    err = np.column_stack([0.03 * x[:, 0] + 0.01, 0.01 + 0 * x[:, 0]])
    b, exact = information.leave_group_out_linear(x, err, g)
    _, mild = information.leave_group_out_linear(x, err, g, ridge=1.0)
    _, huge = information.leave_group_out_linear(x, err, g, ridge=1e9)
    assert exact < 1e-12 < mild < huge
    # an infinite penalty leaves the constant: the mean error of the other groups
    assert huge == pytest.approx(np.abs(err - err.mean(axis=0)).mean(), rel=0.05)
