"""Bicycle and e-bike chains (2.59)-(2.62), EU assist limits, EMS, batch = online, profiles."""
import json
import math

import numpy as np
import pytest

from energy_models import build_powertrain, ConfigError, OnlineEstimator, simulate
from energy_models.bicycle import assist_fade, chain_ratios, CyclistState
from energy_models.cyclist import WBAL_MODELS
from energy_models.cycling_profile import (behaviour_power, grade_from_elevation,
                                           nominal_power, route_profile)
from energy_models.estimator import EstimatorState
from nodes.common.config import load_config

RPM = 2 * math.pi / 60
KMH = 1 / 3.6


@pytest.fixture(scope='module')
def bike():
    return build_powertrain(load_config('bicycle'))


@pytest.fixture(scope='module')
def ebike():
    return build_powertrain(load_config('ebike'))


def hilly_route(length_m=8000.0):
    d = np.linspace(0.0, length_m, 801)
    z = 60.0 * np.sin(d / 1200.0) + 15.0 * np.sin(d / 300.0)
    return d, z


# ----------------------------------------------------------------- chain and rider power


def test_chain_equations_hand_calculation(bike):
    """Flat, 8 m/s: P_c = F_p v / η_t, F_c = r_w F_p / (γ η l_c), ω_c = γ v / r_w."""
    t = np.arange(0.0, 11.0)
    r = simulate(bike, t, np.full(11, 8.0), 0.0)
    o = r.outputs
    f_res = 0.004 * 85.0 * 9.81 + 0.5 * 1.2 * 0.88 * 0.375 * 64.0
    assert o['wheel_force_n'][0] == pytest.approx(f_res, rel=1e-12)
    assert o['cyclist_power_w'][0] == pytest.approx(f_res * 8.0 / 0.976, rel=1e-12)
    gamma = o['chain_ratio'][0]
    assert o['cadence_radps'][0] == pytest.approx(gamma * 8.0 / 0.335, rel=1e-12)
    f_c = 0.335 * f_res / (gamma * 0.976 * 0.1725)
    assert o['pedal_force_n'][0] == pytest.approx(f_c, rel=1e-12)
    assert f_c * 0.1725 * o['cadence_radps'][0] == pytest.approx(o['cyclist_power_w'][0])
    p_h = o['cyclist_power_w'][0] / bike.cyclist.metabolic_power(1.0, 1.0) * 0 + \
        bike.cyclist.metabolic_power(o['cyclist_power_w'][0], o['cadence_radps'][0])
    assert o['metabolic_power_w'][0] == pytest.approx(p_h)
    assert r.summary['metabolic_energy_j'] == pytest.approx(10 * p_h, rel=1e-12)


def test_gears_and_cadence_seeking_rule(bike):
    ratios = chain_ratios([50, 34], [11, 28])
    np.testing.assert_allclose(ratios, [28 / 34, 28 / 50, 11 / 34, 11 / 50])
    v = np.concatenate([np.linspace(2, 14, 300), np.linspace(14, 2, 300)])
    t = np.arange(len(v), dtype=float)
    o = simulate(bike, t, v, 0.0).outputs
    cad = o['cadence_radps']
    lo, hi = bike.cadence_low, bike.cadence_high
    inside = (o['speed_mps'] > 3.5) & (o['speed_mps'] < 13.5)  # band reachable with 34/28..50/11
    assert np.all((cad[inside] >= lo - 1e-9) & (cad[inside] <= hi + 1e-9))
    # hysteresis: shifting up on the way up and down on the way down at different speeds
    g = o['gear']
    assert np.all(np.diff(g[:299]) >= 0) and np.all(np.diff(g[300:]) <= 0)
    assert g.max() == len(bike.gear_ratios) - 1 or o['speed_mps'].max() < 13.5


def test_coasting_and_braking_rider_idle(bike):
    t = np.arange(0.0, 11.0)
    v = np.linspace(12.0, 4.0, 11)
    o = simulate(bike, t, v, 0.0).outputs        # decelerating hard: braking
    assert np.all(o['cyclist_power_w'] == 0) and np.all(o['cadence_radps'] == 0)
    np.testing.assert_allclose(o['metabolic_power_w'], bike.cyclist.rest_power_w)
    assert np.all(o['friction_brake_power_w'] >= 0) and o['friction_brake_power_w'].sum() > 0


# ----------------------------------------------------------------- e-bike limits


def test_eu_assist_limits(ebike):
    v = np.concatenate([np.linspace(0, 9, 200), np.full(50, 9.0)])
    t = np.arange(len(v), dtype=float)
    r = simulate(ebike, t, v, 0.06)                       # 6 % climb: big demand
    o = r.outputs
    pm, vm = o['motor_mech_power_w'], o['speed_mps']
    assert pm.max() <= 250.0 + 1e-9
    assert pm.max() > 200.0
    assert np.all(pm[vm >= 25 * KMH] == 0)
    f0, f1 = ebike.fade_start, ebike.cutoff
    assert f0 == pytest.approx(23 * KMH, abs=1e-3) and f1 == pytest.approx(25 * KMH, abs=1e-3)
    fade = (vm > f0) & (vm < f1)
    assert fade.sum() > 5
    assert np.all(pm[fade] <= 250 * (f1 - vm[fade]) / (f1 - f0) + 1e-9)
    # the rider covers the rest: rider + motor = demand F_p v / η_t
    demand = np.where(o['wheel_force_n'] > 0, o['wheel_force_n'] * vm / 0.96, 0.0)
    np.testing.assert_allclose(o['cyclist_power_w'] + pm, demand, rtol=1e-9, atol=1e-9)
    assert r.summary['battery_energy_j'] > 0 and r.summary['soc_final'] < 0.95
    np.testing.assert_allclose(assist_fade([0, 23 * KMH, 24 * KMH, 25 * KMH, 30 * KMH],
                                           23 * KMH, 25 * KMH), [1, 1, 0.5, 0, 0])


def test_no_assist_when_not_pedalling(ebike):
    t = np.arange(0.0, 61.0)
    o = simulate(ebike, t, np.full(61, 5.0), -0.08).outputs    # descent: F_w < 0
    assert np.all(o['motor_mech_power_w'] == 0) and np.all(o['motor_power_w'] == 0)
    # a power meter saying the rider does not pedal: no assistance either
    meas = {'cyclist_power_w': np.zeros(61)}
    o2 = simulate(ebike, t, np.full(61, 5.0), 0.03, measured=meas).outputs
    assert np.all(o2['motor_mech_power_w'] == 0)
    meas = {'cyclist_power_w': np.full(61, 120.0)}
    o3 = simulate(ebike, t, np.full(61, 5.0), 0.03, measured=meas).outputs
    np.testing.assert_allclose(o3['motor_mech_power_w'], 120.0)  # u = 0.5: motor = rider
    o4 = simulate(ebike, t, np.full(61, 5.0), 0.03).outputs        # estimate unaffected
    np.testing.assert_allclose(o3['cyclist_power_estimated_w'], o4['cyclist_power_w'])


def test_pedelec_limits_enforced_and_s_pedelec_configurable():
    with pytest.raises(ConfigError, match='EU pedelec'):
        load_config('ebike', ['ebike.max_assist_power_w=500'])
    with pytest.raises(ConfigError, match='EU pedelec'):
        load_config('ebike', ['ebike.cutoff_speed_mps=12.5'])
    with pytest.raises(ConfigError, match='fade_start'):
        load_config('ebike', ['ebike.fade_start_speed_mps=6.99'])
    cfg = load_config('ebike', ['ebike.eu_pedelec=false', 'ebike.max_assist_power_w=500',
                                'ebike.cutoff_speed_mps=12.5', 'ebike.fade_start_speed_mps=11.7',
                                'motor.max_speed_radps=20'])
    pt = build_powertrain(cfg)
    t = np.arange(0.0, 21.0)
    o = simulate(pt, t, np.full(21, 40 * KMH), 0.06).outputs
    assert o['motor_mech_power_w'].max() == pytest.approx(500.0)


def test_power_on_demand_ems():
    base = ['ebike.mode=on_demand']
    t = np.arange(0.0, 121.0)
    v = np.full(121, 5.5)
    cheap = build_powertrain(load_config('ebike', base + ['ebike.equivalence_factor=0.5']))
    dear = build_powertrain(load_config('ebike', base + ['ebike.equivalence_factor=50']))
    oc = simulate(cheap, t, v, 0.04).outputs
    od = simulate(dear, t, v, 0.04).outputs
    levels = set(cheap.levels)
    assert set(np.unique(oc['rider_share'])) <= levels
    assert oc['rider_share'].mean() < od['rider_share'].mean()
    assert np.all(od['rider_share'] == 1.0) and np.all(od['motor_mech_power_w'] == 0)
    # the chosen level minimises J = P_h + ζ P_el among the levels (brute force check)
    k = 10
    dem = np.array([oc['cyclist_power_w'][k] + oc['motor_mech_power_w'][k]])
    w_gear = np.array([oc['chain_ratio'][k] * 5.5 / 0.356])
    costs = []
    for u in cheap.levels:
        p_m, p_c, t_m, w_m, _, _ = cheap._split(np.array([u]), dem, np.array([5.5]), w_gear,
                                                np.array([True]))
        w = np.where(p_c > 0, w_gear, 0.0)
        costs.append(float(cheap.cyclist.metabolic_power(p_c, w)[0]
                           + 0.5 * cheap._electric(t_m, w_m)[0]))
    assert oc['rider_share'][k] == cheap.levels[int(np.argmin(costs))]
    fat = build_powertrain(load_config('ebike', base + ['ebike.ems_objective=fatigue']))
    of = simulate(fat, t, v, 0.04).outputs
    assert np.all(of['cyclist_power_w'] <= 0.8 * 200.0 + 1e-9)


def test_assist_stops_below_soc_min():
    pt = build_powertrain(load_config('ebike', ['battery.capacity_ah=0.1',
                                                'battery.soc_init=0.3',
                                                'electrical.aux_power_w=0']))
    t = np.arange(0.0, 601.0)
    r = simulate(pt, t, np.full(601, 5.0), 0.04)
    o = r.outputs
    low = o['soc_start'] < 0.05
    assert low.any() and (~low).any()
    assert np.all(o['motor_mech_power_w'][low] == 0) and np.all(o['motor_mech_power_w'][~low] > 0)
    assert 0.04 < r.state.soc < 0.05          # the last assisted interval crossed soc_min


# ----------------------------------------------------------------- measured inputs


def test_power_meter_replaces_estimate(bike):
    d, z = hilly_route(3000)
    prof = route_profile(bike, d, z)
    n = len(prof['t_s'])
    meas = np.full(n, 180.0)
    meas[::7] = np.nan                                     # dropouts fall back to the estimate
    cad = np.full(n, 85 * RPM)
    cad[::5] = np.nan
    r = simulate(bike, prof['t_s'], prof['speed_mps'], prof['slope_rad'],
                 measured={'cyclist_power_w': meas, 'cadence_radps': cad})
    o = r.outputs
    m1, c1 = meas[1:], cad[1:]
    use = np.isfinite(m1)
    np.testing.assert_allclose(o['cyclist_power_w'][use], 180.0)
    np.testing.assert_allclose(o['cyclist_power_w'][~use], o['cyclist_power_estimated_w'][~use])
    assert np.all(o['cyclist_source'][use] == 2) and np.all(o['cyclist_source'][~use] == 0)
    np.testing.assert_allclose(o['cadence_radps'][np.isfinite(c1)], 85 * RPM)


# ----------------------------------------------------------------- batch = online


@pytest.mark.parametrize('wbal', WBAL_MODELS)
@pytest.mark.parametrize('recovery', ['skiba', 'constant'])
def test_only_the_configured_wbal_model_runs_and_outputs_are_unchanged(wbal, recovery):
    """The chain evaluates the configured W′ balance only; fatigue and W′bal as with all three.

    Batch, online step and a rest; the other balances are neither output nor tracked (NaN
    in the state).
    """
    cfg = load_config('ebike', overrides=[f'cyclist.wbal_model={wbal}',
                                          f'cyclist.recovery_model={recovery}'])
    few, every = build_powertrain(cfg), build_powertrain(cfg)
    every.wbal_models = WBAL_MODELS
    d, z = hilly_route(3000)
    prof = route_profile(few, d, z)
    t, v, a = prof['t_s'], prof['speed_mps'], prof['slope_rad']
    meas = prof['cyclist_power_w'] * 1.4 + 80.0
    r_few = simulate(few, t, v, a, measured={'cyclist_power_w': meas})
    r_all = simulate(every, t, v, a, measured={'cyclist_power_w': meas})
    chosen = r_all.outputs['w_prime_balance_j']
    assert chosen.min() < 0.9 * chosen[0] and r_all.outputs['fatigue'].max() > 0.01
    others = [m for m in WBAL_MODELS if m != wbal]
    assert set(r_all.outputs) - set(r_few.outputs) == {f'w_prime_balance_{m}_j' for m in others}
    for key, arr in r_few.outputs.items():
        np.testing.assert_array_equal(arr, r_all.outputs[key], err_msg=key)
    est = OnlineEstimator(few)
    rows = [est.step(t[k], v[k], a[k], {'cyclist_power_w': meas[k]}).outputs
            for k in range(len(t))][1:]
    for key in ('fatigue', 'w_prime_balance_j', f'w_prime_balance_{wbal}_j', 'exhausted'):
        np.testing.assert_allclose([row[key] for row in rows], r_all.outputs[key], rtol=1e-12,
                                   atol=1e-9, err_msg=key)
    ps = est.state.powertrain
    assert ps.w_prime_balance_j == getattr(ps, f'wbal_{wbal}_j')
    assert ps.fatigue == pytest.approx(r_all.state.fatigue, rel=1e-12)
    for m in others:
        assert math.isnan(getattr(r_few.state, f'wbal_{m}_j'))
        assert math.isnan(getattr(ps, f'wbal_{m}_j'))
        assert math.isfinite(getattr(r_all.state, f'wbal_{m}_j'))
    rest_few, rest_all = few.rest(r_few.state, 90.0), every.rest(r_all.state, 90.0)
    assert rest_few.fatigue == rest_all.fatigue < r_all.state.fatigue
    assert rest_few.w_prime_balance_j == rest_all.w_prime_balance_j > chosen[-1]


@pytest.mark.parametrize('name', ['bicycle', 'ebike'])
def test_batch_equals_online_and_state_round_trip(name):
    pt = build_powertrain(load_config(name))
    pt.wbal_models = WBAL_MODELS                   # every W′ balance model, not only the chosen
    d, z = hilly_route(6000)
    prof = route_profile(pt, d, z)
    t, v, a = prof['t_s'], prof['speed_mps'], prof['slope_rad']
    n = len(t)
    meas = prof['cyclist_power_w'] * 1.4 + 80.0    # hard: some W′ spent
    meas[200:260] = np.nan
    measured = {'cyclist_power_w': meas}
    r = simulate(pt, t, v, a, measured=measured)
    est = OnlineEstimator(pt)
    rows = []
    for k in range(n):
        if k == n // 2:                            # save, restore through JSON, continue
            saved = json.loads(json.dumps(est.state.to_dict()))
            est = OnlineEstimator(pt, EstimatorState.from_dict(saved, CyclistState))
        s = est.step(t[k], v[k], a[k], {'cyclist_power_w': meas[k]})
        if s.outputs is not None:
            rows.append(s.outputs)
    assert len(rows) == n - 1
    for key in ('cyclist_power_w', 'metabolic_power_w', 'fatigue', 'w_prime_balance_j',
                'w_prime_balance_integral_j', 'w_prime_balance_bartram_j', 'cadence_radps',
                'gear') + (('soc', 'motor_power_w', 'electric_power_w') if name == 'ebike'
                           else ()):
        np.testing.assert_allclose([row[key] for row in rows], r.outputs[key], rtol=1e-9,
                                   atol=1e-9, err_msg=key)
    for f in ('fatigue', 'wbal_differential_j', 'wbal_integral_j', 'wbal_bartram_j', 'gear',
              'sub_cp_work_j', 'sub_cp_time_s'):
        assert getattr(est.state.powertrain, f) == pytest.approx(getattr(r.state, f),
                                                                 rel=1e-9, abs=1e-9), f
    assert r.outputs['fatigue'].max() > 0.05
    assert est.summary()['metabolic_energy_j'] == pytest.approx(
        r.summary['metabolic_energy_j'], rel=1e-9)
    st = r.state
    back = CyclistState.from_dict(json.loads(json.dumps(st.to_dict())))
    assert json.dumps(back.to_dict()) == json.dumps(st.to_dict())
    assert 0.0 <= st.fatigue <= 1.0


def test_batch_is_fast(bike):
    import time
    n = 36000                                      # 10 h at 1 Hz
    t = np.arange(n, dtype=float)
    v = 7 + 2 * np.sin(t / 60.0)
    a = 0.03 * np.sin(t / 400.0)
    t0 = time.perf_counter()
    simulate(bike, t, v, a)
    assert time.perf_counter() - t0 < 2.0


# ----------------------------------------------------------------- behaviour model


def test_behaviour_regimes(bike):
    p_nom = nominal_power(bike.road, 7.5, bike.efficiency)
    f = 0.004 * 85 * 9.81 + 0.5 * 1.2 * 0.33 * 7.5 ** 2
    assert p_nom == pytest.approx(f * 7.5 / 0.976)
    p = behaviour_power(np.array([1.0, 2.0, 3.0, 4.0, 6.0, 7.5, 7.75, 8.0, 12.0]),
                        p_nom, 7.5, 4.0, 250.0)
    np.testing.assert_allclose(p, [250, 250, p_nom + (250 - p_nom) * 0.5, p_nom, p_nom, p_nom,
                                   0.5 * p_nom, 0, 0])
    # flat route: cruise settles near the comfort speed
    d = np.linspace(0, 5000, 51)
    prof = route_profile(bike, d, np.zeros(51))
    tail = prof['speed_mps'][prof['t_s'] > 120]
    assert np.all(np.abs(tail - 7.5) < 0.5)
    # steep climb: below the minimum speed, pushing harder than nominal
    prof = route_profile(bike, d, 0.08 * d)
    tail = prof['t_s'] > 60
    assert np.all(prof['speed_mps'][tail] < 4.0)
    assert np.all(prof['cyclist_power_w'][tail] > p_nom) and np.all(prof['regime'][tail] == 3)
    # long steep descent: brakes at the feared speed, never above
    prof = route_profile(bike, d, -0.10 * d, v0_mps=5.0)
    assert prof['speed_mps'].max() <= 15.0 + 1e-9
    assert (prof['regime'] == 0).sum() > 10 and np.all(prof['cyclist_power_w'][-10:] == 0)
    # forward power and the backward estimate from the generated speeds agree in energy
    d, z = hilly_route()
    prof = route_profile(bike, d, z)
    o = simulate(bike, prof['t_s'], prof['speed_mps'], prof['slope_rad']).outputs
    e_fwd = np.sum(prof['cyclist_power_w'][:-1] * np.diff(prof['t_s']))
    assert np.sum(o['cyclist_power_w'] * o['dt_s']) == pytest.approx(e_fwd, rel=0.02)


def test_ebike_route_uses_assist(ebike):
    d, z = hilly_route()
    prof = route_profile(ebike, d, z)
    assert prof['assist_power_w'].max() <= 250 + 1e-9 and prof['assist_power_w'].max() > 50
    r = simulate(ebike, prof['t_s'], prof['speed_mps'], prof['slope_rad'])
    assert r.summary['battery_energy_j'] > 0


def test_grade_from_noisy_elevation():
    rng = np.random.default_rng(3)
    d = np.cumsum(np.full(2000, 5.0))                        # 10 km, 5 m spacing
    true_grade = 0.05 * np.sin(d / 800.0)
    z = np.cumsum(true_grade * 5.0) + 100
    noisy = z + rng.normal(0, 1.0, len(z))
    noisy[[100, 700, 1500]] += [40.0, -35.0, 60.0]            # GPS altitude spikes
    g = grade_from_elevation(d, noisy)
    naive = np.gradient(noisy, d)
    err = np.sqrt(np.mean((g - true_grade) ** 2))
    assert err < 0.01 and err < 0.1 * np.sqrt(np.mean((naive - true_grade) ** 2))
    assert np.abs(g).max() <= 0.25
    # standing still (distance not advancing) with drifting elevation: no grade spike
    d2 = np.concatenate([np.linspace(0, 500, 101), np.full(60, 500.0),
                         np.linspace(505, 1000, 100)])
    z2 = np.concatenate([np.zeros(101), np.linspace(0, 8, 60), np.full(100, 8.0)])
    g2 = grade_from_elevation(d2, z2)
    assert np.abs(g2).max() < 1e-9


def test_plain_powertrain_state_is_upgraded(bike):
    from energy_models import PowertrainState
    t = np.arange(0.0, 11.0)
    r = simulate(bike, t, np.full(11, 8.0), 0.0, state=PowertrainState(gear=3))
    assert isinstance(r.state, CyclistState)
    assert r.state.w_prime_balance_j == pytest.approx(20000.0)
    st = bike.rest(r.state, 60.0)
    assert st.fatigue == 0.0 and st.gear == r.state.gear
