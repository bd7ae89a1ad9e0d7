"""Heart witness: regularised identification (H5), drafting/wind states (H6), fusion sides."""
import numpy as np
import pytest

from energy_models.cycling_heart import (DRAFT_RANGE, fuse_power, heart_power, HeartPrior,
                                         identify_heart, MIN_SEGMENT_WINDOWS,
                                         segment_states, WIND_MAX_MPS)
from nodes.rides.heart import FUSION, heart_witness


def narrow_windows(seed=1, n=60, lo=230.0, hi=270.0, noise_bpm=2.5, rest=75.0, k=3.5):
    """Steady windows (dHR/dt 0) in a narrow power band: the intercept is an extrapolation."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(lo, hi, n)
    hm = rest + p / k + rng.normal(0, noise_bpm, n)
    return hm, np.zeros(n), np.arange(n) * 30.0, p


def test_narrow_power_band_is_refused_without_priors_and_placed_by_them():
    hm, hs, tm, p = narrow_windows()
    free, _ = identify_heart(hm, hs, tm, p, taus_s=(30.0,))
    # find a seed whose unconstrained intercept falls outside 30-130 bpm: refused
    seed = 1
    while free is not None:
        seed += 1
        hm, hs, tm, p = narrow_windows(seed)
        free, why = identify_heart(hm, hs, tm, p, taus_s=(30.0,))
    assert 'zero-power heart rate' in why
    m, why = identify_heart(hm, hs, tm, p, taus_s=(30.0,), prior=HeartPrior())
    assert why is None and m.regularised
    assert 60.0 <= m.rest_bpm <= 100.0 and 2.0 <= m.slope_w_per_bpm <= 5.5
    # the MAP line passes through the data: window powers are reproduced within the noise
    ph = heart_power(hm, hs, tm, m)
    assert abs(np.mean(ph - p)) < 5.0
    # the covariance says the intercept is uncertain and the witness extrapolates: its error
    # is larger far from the windows' heart rates than at their centre
    assert m.cov is not None and np.sqrt(m.cov[1][1]) > 2.0
    far = m.sigma_w(np.array([m.rest_bpm + 5.0]), np.zeros(1), np.zeros(1))[0]
    centre = m.sigma_w(np.array([np.mean(hm)]), np.zeros(1), np.zeros(1))[0]
    assert far > centre >= m.rmse_w


def test_prior_limits_strong_gives_the_prior_weak_gives_least_squares():
    rng = np.random.default_rng(4)
    p = rng.uniform(0.0, 400.0, 200)             # wide power range: the data place the line
    hm = 62.0 + p / 4.2 + rng.normal(0, 1.0, 200)
    hs, tm = np.zeros(200), np.arange(200) * 30.0
    ols, _ = identify_heart(hm, hs, tm, p, taus_s=(30.0,))
    weak, _ = identify_heart(hm, hs, tm, p, taus_s=(30.0,), always_prior=True,
                             prior=HeartPrior(strength=1e-3))
    assert weak.regularised and not ols.regularised
    assert weak.slope_w_per_bpm == pytest.approx(ols.slope_w_per_bpm, rel=0.01)
    assert weak.rest_bpm == pytest.approx(ols.rest_bpm, abs=0.3)   # 0.25 bpm grid
    assert ols.slope_w_per_bpm == pytest.approx(4.2, rel=0.03)
    strong, _ = identify_heart(hm, hs, tm, p, taus_s=(30.0,), always_prior=True,
                               prior=HeartPrior(rest_bpm=90.0, slope_w_per_bpm=3.0,
                                                strength=1e4))
    assert strong.rest_bpm == pytest.approx(90.0, abs=0.3)
    assert strong.slope_w_per_bpm == pytest.approx(3.0, rel=0.01)
    # a heart rate that falls with power is refused even with priors
    bad, why = identify_heart(200.0 - p / 4.0, hs, tm, p, taus_s=(30.0,), prior=HeartPrior())
    assert bad is None and 'does not follow power' in why


def states_windows(seed=2, n_seg=3, seg=30):
    """Window means of a ride of 3 segments: still solo, a wind (3, -2) m/s, 30 % drafting."""
    rng = np.random.default_rng(seed)
    n = n_seg * seg
    v = rng.uniform(7.0, 11.0, n)
    ang = np.cumsum(rng.uniform(-0.6, 0.6, n))                # the road turns
    ue, un = np.sin(ang), np.cos(ang)
    aero = 0.5 * 1.2 * 0.32 * v ** 3
    rest = rng.uniform(40.0, 120.0, n)                        # rolling, gravity, inertia
    phys = rest + aero
    wind = np.zeros((n, 2))
    wind[seg:2 * seg] = (3.0, -2.0)
    delta = np.zeros(n)
    delta[2 * seg:] = 0.3
    rel = 1.0 - (wind[:, 0] * ue + wind[:, 1] * un) / v
    true = rest + (1.0 - delta) * aero * rel * np.abs(rel)
    heart = true + rng.normal(0, 8.0, n)
    return phys, heart, aero, v, (ue, un), true, seg


def test_segment_states_recover_a_known_wind_and_drafting():
    phys, heart, aero, v, hd, true, seg = states_windows()
    out, d, w = segment_states(phys, heart, 8.0, aero, v, np.ones(len(v), bool), seg,
                               sd_draft=1.0, sd_wind_mps=10.0, heading=hd)
    assert d[0] == pytest.approx(0.0, abs=0.1) and np.hypot(*w[0]) < 0.8
    assert w[1] == pytest.approx([3.0, -2.0], abs=0.5) and d[1] < 0.1
    assert d[2] == pytest.approx(0.3, abs=0.1) and np.hypot(*w[2]) < 0.8
    rms = lambda x: np.sqrt(np.mean((x - true) ** 2))  # noqa: E731
    assert rms(out) < 0.3 * rms(phys)
    # without the heading only drafting is estimated; the wind segment is then not explained
    out2, d2, w2 = segment_states(phys, heart, 8.0, aero, v, np.ones(len(v), bool), seg,
                                  sd_draft=1.0, sd_wind_mps=10.0, heading=None)
    assert not w2.any() and d2[2] == pytest.approx(0.3, abs=0.1)
    seg2 = slice(seg, 2 * seg)
    assert np.sqrt(np.mean((out2 - true)[seg2] ** 2)) > np.sqrt(np.mean((out - true)[seg2] ** 2))


def test_segment_states_bounds_priors_and_too_few_windows():
    phys, heart, aero, v, hd, true, seg = states_windows()
    ones = np.ones(len(v), bool)
    # a heart saying 90 % less drag: delta held at the upper bound; more drag: at 0
    _, d, _ = segment_states(phys, phys - 0.9 * aero, 8.0, aero, v, ones, seg, 1.0)
    assert np.allclose(d, DRAFT_RANGE[1])
    _, d, _ = segment_states(phys, phys + 0.5 * aero, 8.0, aero, v, ones, seg, 1.0)
    assert np.allclose(d, 0.0)
    # a wind beyond the bound is scaled to it
    _, _, w = segment_states(phys, phys - 3.0 * aero * hd[0] / v * 15.0, 8.0, aero, v, ones,
                             seg, 0.01, 100.0, hd)
    assert np.hypot(*w.T).max() == pytest.approx(WIND_MAX_MPS)
    # a tight prior keeps the states near zero; too few eligible windows: no state, physics
    _, d, w = segment_states(phys, heart, 8.0, aero, v, ones, seg, 1e-4, 1e-4, hd)
    assert np.abs(d).max() < 1e-3 and np.abs(w).max() < 1e-3
    few = np.zeros(len(v), bool)
    few[:MIN_SEGMENT_WINDOWS - 1] = True
    out, d, w = segment_states(phys, heart, 8.0, aero, v, few, seg, 1.0, 10.0, hd)
    assert not d.any() and not w.any() and np.array_equal(out, phys)


def test_two_sided_fusion_uses_a_heart_above_the_physics_only_when_asked():
    f, u = fuse_power([200.0, 300.0], [260.0, 150.0], 20.0, [100.0] * 2, [True, True],
                      z=0.0, c_aero=0.1, sigma0_w=10.0)
    assert list(u) == [False, True] and f[0] == 200.0
    f, u = fuse_power([200.0, 300.0], [260.0, 150.0], np.array([20.0, 20.0]), [100.0] * 2,
                      [True, True], z=0.0, c_aero=0.1, sigma0_w=10.0, z_up=1.0)
    w = 20.0 ** 2 / (20.0 ** 2 + 20.0 ** 2)
    np.testing.assert_allclose(f, [200 + w * 60, 300 - w * 150])
    f, u = fuse_power([200.0], [210.0], 20.0, [100.0], [True], z=0.0, z_up=1.0)
    assert not u[0]                                     # within one standard error: physics


def test_witness_with_states_on_a_synthesised_group_ride():
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location(
        "heart_tests", Path(__file__).with_name("test_cyclist_heart.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    drafting_ride, window_mean = mod.drafting_ride, mod.window_mean
    t, dt, phys, v, slope, hr, true, draft = drafting_ride()
    f = dict(FUSION, seg_windows=20, sd_draft=0.3, fuse=False)
    fused, rep = heart_witness(t, dt, phys, v, slope, hr, 0.32, fusion=f)
    assert len(rep['states']['drafting']) == int(np.ceil(len(window_mean(t, dt, v)) / 20))
    dw = window_mean(t, dt, draft.astype(float)) > 0.5
    err = lambda x: np.sqrt(np.mean((window_mean(t, dt, x) - window_mean(t, dt, true))  # noqa
                                    [dw] ** 2))
    assert err(fused) < 0.6 * err(phys)
    assert max(rep['states']['drafting']) > 0.2


def test_ride_witness_uses_the_priors_where_the_climbs_extrapolate_and_says_so():
    from energy_models.cycling_heart import HeartModel, simulate_heart
    true_model = HeartModel(rest_bpm=70.0, slope_w_per_bpm=3.5, tau_s=30.0)
    for seed in range(40):                       # a ride whose free fit is refused
        rng = np.random.default_rng(seed)
        n = 7200
        t = np.arange(n, dtype=float)
        climb = (t // 600) % 2 == 0
        true = np.where(climb, 250.0 + rng.normal(0, 3.0, n // 60).repeat(60), 150.0)
        hr = np.round(simulate_heart(t, true, true_model) + rng.normal(0, 2.0, n))
        phys = true + rng.normal(0, 25.0, n)
        args = (t[1:], np.diff(t), phys[:-1], np.where(climb, 5.0, 9.0)[:-1],
                np.arctan(np.where(climb, 0.06, 0.0))[:-1], hr[1:], 0.32)
        _, off = heart_witness(*args, fusion=dict(FUSION, prior=0.0))
        if off['model'] is None and 'zero-power heart rate' in off['reason']:
            break
    else:
        pytest.fail('no synthesised ride with an extrapolated intercept')
    fused, on = heart_witness(*args)
    assert on['model']['regularised'] and 'population priors' in on['source']
    assert 40.0 <= on['model']['rest_bpm'] <= 110.0
    assert on['model']['rest_sd_bpm'] > 0
    from nodes.rides.heart import heart_text
    assert 'population priors' in heart_text(on)


def test_significance_gate_keeps_clear_states_and_drops_noise():
    phys, heart, aero, v, hd, true, seg = states_windows()
    ones = np.ones(len(v), bool)
    rng = np.random.default_rng(9)
    noise_only = phys + rng.normal(0, 8.0, len(v))          # the heart agrees with the physics
    _, d, w = segment_states(phys, noise_only, 8.0, aero, v, ones, seg, 1.0, 10.0, hd,
                             min_z=3.0)
    assert not d.any() and not w.any()
    _, d0, _ = segment_states(phys, noise_only, 8.0, aero, v, ones, seg, 1.0, 10.0, hd)
    assert d0.any()                                          # ungated, noise leaves a state
    _, d, w = segment_states(phys, heart, 8.0, aero, v, ones, seg, 1.0, 10.0, hd, min_z=3.0)
    assert d[2] == pytest.approx(0.3, abs=0.1) and np.hypot(*w[1]) > 3.0
