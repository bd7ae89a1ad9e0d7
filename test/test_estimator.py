"""Batch equals online step; the online guard against bad samples; state persistence."""
import json

import numpy as np
import pytest

from energy_models import OnlineEstimator, simulate, Status
from energy_models.estimator import EstimatorState
from energy_models.summary import SUMMARY_KEYS
from helpers import cycle, powertrain

CONFIGS = ['icev_compact', 'bev_compact']


def _online(pt, t, v, s, measured=None, est=None):
    est = est or OnlineEstimator(pt)
    rows = []
    for k in range(len(t)):
        meas = {n: a[k] for n, a in (measured or {}).items()}
        r = est.step(t[k], v[k], s[k], meas)
        if r.status == Status.OK:
            rows.append(r.outputs)
    return est, {key: np.array([row[key] for row in rows]) for key in rows[0]}


@pytest.mark.parametrize('config', CONFIGS + ['hev_parallel', 'hev_series', 'ebike', 'bicycle'])
@pytest.mark.parametrize('name', ['udds', 'us06'])
def test_batch_equals_online_step(config, name):
    pt = powertrain(config)
    t, v, s = cycle(name)
    if 'bi' in config:
        v = v * 0.35                                 # a bicycle's speeds
    s = s + 0.02 * np.sin(t / 50)                    # some grade to exercise the slope path
    batch = simulate(pt, t, v, s)
    est, online = _online(pt, t, v, s)
    assert set(online) == set(batch.outputs)
    for key, arr in batch.outputs.items():
        np.testing.assert_allclose(online[key], arr, rtol=1e-12, atol=1e-9, err_msg=key)
    so, sb = est.summary(), batch.summary
    for key in SUMMARY_KEYS:
        if sb[key] is None:
            assert so[key] is None, key
        else:
            assert so[key] == pytest.approx(sb[key], rel=1e-10, abs=1e-9), key


def test_batch_equals_online_with_measured_inputs():
    pt = powertrain('bev_compact')
    t, v, s = cycle('udds')
    rng = np.random.default_rng(0)
    p_meas = np.where(rng.random(len(t)) < 0.5, rng.normal(5e3, 3e3, len(t)), np.nan)
    batch = simulate(pt, t, v, s, measured={'battery_power_w': p_meas})
    _, online = _online(pt, t, v, s, measured={'battery_power_w': p_meas})
    np.testing.assert_allclose(online['soc'], batch.outputs['soc'], rtol=1e-12)
    np.testing.assert_array_equal(online['motor_source'], batch.outputs['motor_source'])
    assert (batch.outputs['motor_source'] == 2).sum() == np.isfinite(p_meas[1:]).sum()


def test_bad_samples_rejected_and_counted():
    pt = powertrain('bev_compact')
    est = OnlineEstimator(pt, max_gap_s=5.0)
    assert est.step(0.0, 0.0).status == Status.FIRST
    assert est.step(1.0, float('nan')).status == Status.BAD_SPEED
    assert est.step(1.0, -3.0).status == Status.BAD_SPEED
    assert est.step(1.0, 1e4).status == Status.BAD_SPEED
    assert est.step(1.0, 1.0).status == Status.OK
    assert est.step(1.0, 1.0).status == Status.BAD_STAMP           # repeated
    assert est.step(0.5, 1.0).status == Status.BAD_STAMP           # slightly out of order
    assert est.step(float('inf'), 1.0).status == Status.BAD_STAMP
    r = est.step(2.0, 2.0, float('nan'))                            # NaN slope → 0
    assert r.status == Status.OK and r.outputs['slope_rad'] == 0.0
    c = est.state.counters
    assert (c['bad_speed'], c['bad_stamp'], c['ok'], c['first']) == (3, 3, 2, 1)
    assert np.isfinite(est.summary()['battery_energy_j'])


def test_time_jump_restarts_integration_keeps_totals():
    pt = powertrain('icev_compact')
    t, v, s = cycle('udds')
    t, v, s = t[:300], v[:300], s[:300]
    est = OnlineEstimator(pt, max_gap_s=5.0)
    _online(pt, t, v, s, est=est)
    e1 = est.state.totals['fuel_energy_j']
    # bag loop: the clock jumps back to the start
    r = est.step(t[0], v[0], s[0])
    assert r.status == Status.TIME_JUMP and 'restarted' in r.message
    assert est.state.totals['fuel_energy_j'] == e1
    _online(pt, t[1:], v[1:], s[1:], est=est)
    assert est.state.totals['fuel_energy_j'] == pytest.approx(2 * e1, rel=1e-12)
    # a forward jump (dropout) likewise
    assert est.step(t[-1] + 100, 0.0).status == Status.TIME_JUMP
    assert est.state.counters['time_jump'] == 2


def test_state_roundtrip_restart_continues_identically():
    pt = powertrain('bev_compact')
    t, v, s = cycle('wltc3b')
    ref, _ = _online(pt, t, v, s)
    est = OnlineEstimator(pt)
    half = len(t) // 2
    _online(pt, t[:half], v[:half], s[:half], est=est)
    saved = json.loads(json.dumps(est.state.to_dict()))           # through a JSON state file
    restored = OnlineEstimator(pt, EstimatorState.from_dict(saved))
    _online(pt, t[half:], v[half:], s[half:], est=restored)
    assert restored.state.powertrain.soc == pytest.approx(ref.state.powertrain.soc, rel=1e-13)
    assert restored.summary()['battery_energy_j'] == pytest.approx(
        ref.summary()['battery_energy_j'], rel=1e-12)
    assert restored.summary()['soc_initial'] == ref.summary()['soc_initial']


def test_reset_totals_keeps_soc():
    pt = powertrain('bev_compact')
    t, v, s = cycle('udds')
    est, _ = _online(pt, t, v, s)
    soc = est.state.powertrain.soc
    est.reset_totals()
    assert est.state.totals == {} and est.state.powertrain.soc == soc
    assert est.summary()['battery_energy_j'] == 0.0 and est.summary()['soc_initial'] == soc


def test_gear_state_carried_between_chunks_equals_whole():
    pt = powertrain('icev_compact')
    t, v, s = cycle('wltc3b')
    whole = simulate(pt, t, v, s)
    state = None
    parts = []
    for a, b in ((0, 600), (599, 1200), (1199, len(t))):
        r = simulate(pt, t[a:b], v[a:b], s[a:b], state=state)
        state = r.state
        parts.append(r.outputs['fuel_power_w'])
    np.testing.assert_allclose(np.concatenate(parts), whole.outputs['fuel_power_w'], rtol=1e-13)


def test_fatigue_in_summary_batch_and_online():
    pt = powertrain('bicycle')
    t = np.arange(0, 1200.0)
    v = np.clip(np.minimum(t / 5, 9.0), 0, None)
    s = np.where((t > 300) & (t < 700), 0.06, 0.0)           # a 6 % climb in the middle
    batch = simulate(pt, t, v, s)
    est, online = _online(pt, t, v, s)
    for summ in (batch.summary, est.summary()):
        assert summ['fatigue_final'] == pytest.approx(batch.outputs['fatigue'][-1], rel=1e-9)
        assert summ['fatigue_max'] == pytest.approx(batch.outputs['fatigue'].max(), rel=1e-9)
        assert summ['metabolic_energy_j'] > 0
    assert batch.summary['fatigue_max'] > batch.summary['fatigue_final'] >= 0


@pytest.mark.parametrize('config', ['icev_compact', 'bev_compact', 'hev_parallel', 'ebike'])
def test_step_many_equals_step_by_step(config):
    """Batches of samples (any split, with bad samples and time jumps) = one step at a time."""
    pt = powertrain(config)
    t, v, s = cycle('udds')
    t, v, s = t[:600].copy(), v[:600].copy(), s[:600] + 0.01
    if config == 'ebike':
        v = v * 0.35
    v[50] = np.nan                       # bad speed
    v[51] = -1.0
    t[120] = t[119]                      # repeated stamp
    t[300:] += 30.0                      # dropout (forward jump)
    t[450:] -= 200.0                     # bag loop (backward jump)
    meas = {'battery_power_w': np.where(np.arange(600) % 7 == 0, 4000.0, np.nan)} \
        if pt.has_battery else {}
    one = OnlineEstimator(pt)
    rows, statuses = [], []
    for k in range(600):
        r = one.step(t[k], v[k], s[k], {n: a[k] for n, a in meas.items()})
        statuses.append(int(r.status))
        if r.status == Status.OK:
            rows.append(r.outputs)
    many = OnlineEstimator(pt)
    got_status, parts = [], []
    rng = np.random.default_rng(5)
    cuts = np.sort(rng.choice(np.arange(1, 600), 12, replace=False))
    for a, b in zip(np.concatenate(([0], cuts)), np.concatenate((cuts, [600]))):
        st, out = many.step_many(t[a:b], v[a:b], s[a:b], {n: x[a:b] for n, x in meas.items()})
        got_status += st.tolist()
        if out:
            parts.append(out)
    assert got_status == statuses
    for key in rows[0]:
        ref = np.array([r[key] for r in rows], dtype=float)
        got = np.concatenate([p[key] for p in parts]).astype(float)
        np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-9, err_msg=key)
    assert many.state.counters == one.state.counters
    for key, x in one.state.totals.items():
        assert many.state.totals[key] == pytest.approx(x, rel=1e-10, abs=1e-9), key


@pytest.mark.parametrize('config', ['hev_parallel', 'ebike', 'bev_compact'])
def test_one_interval_totals_equal_the_reductions(config):
    """The float fast path of summary.totals (one interval) equals the array reductions."""
    from energy_models import summary as sm
    pt = powertrain(config)
    t, v, s = cycle('udds')
    out = simulate(pt, t, v, s).outputs
    checked = set()
    for k in np.flatnonzero(np.diff(out['wheel_power_w'] > 0))[:20].tolist() + [0, 5]:
        piece = {key: a[k:k + 2] for key, a in out.items()}     # two intervals: reductions
        one = {key: a[k:k + 1] for key, a in out.items()}
        rest = {key: a[k + 1:k + 2] for key, a in out.items()}
        want = sm.totals(piece)
        got = sm.add_totals(sm.totals(one), sm.totals(rest))
        assert set(got) == set(want)
        for key, x in want.items():
            assert got[key] == pytest.approx(x, rel=1e-15, abs=1e-12), key
            assert type(got[key]) is type(x), key
        checked |= {key for key, x in want.items() if x}
    assert {'traction_energy_j', 'braking_energy_j', 'soc_min'} <= checked or config == 'ebike'


@pytest.mark.parametrize('config', ['hev_series', 'ebike', 'icev_compact'])
def test_running_totals_accumulated_in_place_equal_add_totals(config):
    """accumulate_one (the step's running totals) = add_totals(run, totals_one(x)), bit for bit."""
    from energy_models import summary as sm
    pt = powertrain(config)
    t, v, s = cycle('us06')
    out = simulate(pt, t, v, s).outputs
    run, want = {}, {}
    for k in range(len(out['dt_s'])):
        x = {key: a[k].item() for key, a in out.items()}
        want = sm.add_totals(want, sm.totals_one(x)) if want else sm.totals_one(x)
        assert sm.accumulate_one(run, x) is run
    assert list(run) == list(want)
    for key, x in want.items():
        assert run[key] == x and type(run[key]) is type(x), key
    assert run['intervals'] == len(out['dt_s']) and run['braking_energy_j'] < 0
    assert config == 'icev_compact' or run['soc_min'] < run['soc_max']


def test_running_totals_follow_the_output_names_of_each_interval():
    """Intervals of two chains alternating (names change every call): each total stays right.

    The compiled plan of the last names is reused only for the same names: an e-bike and a
    hybrid interval in turn each get their own sums (fuel only in the hybrid's, metabolic
    energy and fatigue extrema only in the e-bike's), equal to add_totals bit for bit.
    """
    from energy_models import summary as sm
    t, v, s = cycle('udds')
    outs = [simulate(powertrain(c), t, v * f, s).outputs
            for c, f in (('ebike', 0.35), ('hev_parallel', 1.0))]
    runs, wants = [{}, {}], [{}, {}]
    for k in range(200):
        for j, out in enumerate(outs):
            x = {key: a[k].item() for key, a in out.items()}
            wants[j] = sm.add_totals(wants[j], sm.totals_one(x))
            sm.accumulate_one(runs[j], x)
    for run, want in zip(runs, wants):
        assert run == want and list(run) == list(want)
    assert 'metabolic_energy_j' in runs[0] and 'fuel_energy_j' not in runs[0]
    assert runs[1]['fuel_energy_j'] > 0 and 'fatigue_max' not in runs[1]


def test_step_guard_fast_path_decides_as_the_full_guard():
    """step's in-order fast path and the full guard (_admit) give the same status everywhere.

    Samples on every edge the fast path tests (speed at 0 and at the limit, just above it,
    an infinite speed under an infinite limit, a step of exactly max_gap_s and just over,
    stamps at ±MAX_STAMP_S, a repeat): each status, the counters and the last sample of
    stepping equal those of the full guard called on the same samples.
    """
    from energy_models.profile import MAX_STAMP_S
    inf = float('inf')
    cases = {70.0: [(0.0, 1.0), (1.0, 0.0), (2.0, 70.0), (3.0, 70.0000001), (7.0, 3.0),
                    (12.0000001, 3.0), (14.0, inf), (14.0, 2.0), (15.0, float('nan')),
                    (16.0, 1.0), (16.0, 1.0), (15.5, 1.0), (-MAX_STAMP_S, 1.0),
                    (-MAX_STAMP_S + 1.0, 1.0),
                    (MAX_STAMP_S, 1.0), (MAX_STAMP_S * 1.5, 1.0)],
             1e4: [(0.0, 1.0), (1.0, inf), (2.0, 1e4), (3.0, 1.0)]}
    statuses = {}
    for vmax, samples in cases.items():
        est, ref = (OnlineEstimator(powertrain('bev_compact'), max_gap_s=5.0,
                                    max_speed_mps=vmax) for _ in range(2))
        statuses[vmax] = []
        for t, v in samples:
            got = est.step(t, v).status
            assert got is ref._admit(t, v, 0.0)[0], (t, v)
            statuses[vmax].append(got)
        assert est.state.counters == ref.state.counters
        assert (est.state.last_t, est.state.last_v) == (ref.state.last_t, ref.state.last_v)
    assert statuses[70.0] == [Status.FIRST, Status.OK, Status.OK, Status.BAD_SPEED, Status.OK,
                              Status.TIME_JUMP, Status.BAD_SPEED, Status.OK, Status.BAD_SPEED,
                              Status.OK, Status.BAD_STAMP, Status.BAD_STAMP, Status.TIME_JUMP,
                              Status.OK, Status.TIME_JUMP,
                              Status.BAD_STAMP]
    assert statuses[1e4] == [Status.FIRST, Status.BAD_SPEED, Status.OK, Status.OK]


@pytest.mark.parametrize('kwargs', [{'max_speed_mps': float('inf')}, {'max_speed_mps': 0.0},
                                    {'max_speed_mps': float('nan')}, {'max_gap_s': -1.0},
                                    {'max_gap_s': float('inf')}])
def test_estimator_limits_must_be_finite(kwargs):
    """An unbounded speed limit would let 1e300 m/s into v**4 (OverflowError): refused."""
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        OnlineEstimator(powertrain('bev_compact'), **kwargs)


def test_running_totals_added_into_partial_totals():
    """accumulate_one into totals lacking some base totals equals add_totals.

    Running totals from an old state file may lack some of the five base totals: they are
    added as add_totals would, and into complete ones by the in-place path.
    """
    from energy_models import summary as sm
    pt = powertrain('bev_compact')
    t, v, s = cycle('udds')
    out = simulate(pt, t[:50], v[:50], s[:50]).outputs
    xs = [{key: a[k].item() for key, a in out.items()} for k in range(len(out['dt_s']))]
    for start in ({'duration_s': 10.0, 'braking_energy_j': -5.0}, {}):
        run, want = dict(start), dict(start)
        for x in xs:
            sm.accumulate_one(run, x)
            want = sm.add_totals(want, sm.totals_one(x))
        assert run == want
        assert run['intervals'] == len(xs)
    assert run['duration_s'] == pytest.approx(t[49] - t[0])
