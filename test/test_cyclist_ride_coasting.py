"""Recorded cadence of zero (coasting) and the drafting / tail-wind diagnostic of ``ride``."""
import json

import numpy as np
import pytest

from energy_models.bicycle import coasting
from energy_models.cycling_fit import crank_power, fit_power
from nodes.cli import main as cli
from nodes.rides.drafting import below_solo_windows, runs_at_least, solo_floor_power
from nodes.rides.readers import write_fit

G = 9.81
CDA, CRR, MASS, ETA = 0.30, 0.006, 80.0, 0.975


def flat_ride(n=2400, v0=9.0, seed=1):
    """1 Hz ride on a gentle roller; power from the explicit energy balance (solo, still air)."""
    rng = np.random.default_rng(seed)
    t = np.arange(float(n))
    v = v0 + 1.5 * np.sin(t / 83.0)
    s = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))))
    z = 200.0 + 6.0 * np.sin(s / 900.0)
    slope = np.arctan(np.gradient(z, s))
    a = np.gradient(v, t)
    p = crank_power((CDA, CRR, MASS, ETA), v, a, slope) + rng.normal(0.0, 4.0, n)
    return dict(t=t, v=v, s=s, z=z, a=a, slope=slope, p=np.maximum(p, 0.0),
                cad=np.full(n, 85.0), lat=45.0 + s / 111195.0, lon=np.full(n, 7.0))


def write(path, r):
    return write_fit(path, r['t'], speed_mps=r['v'], distance_m=r['s'], elevation_m=r['z'],
                     power_w=r['p'], cadence_rpm=r['cad'], lat_deg=r['lat'], lon_deg=r['lon'])


def ride_json(capsys, path, *extra):
    rc = cli.main(['ride', str(path), '--json', *extra])
    assert rc == 0
    return json.loads(capsys.readouterr().out)


def test_coasting_zeroes_the_estimate_only_where_the_cadence_reads_zero():
    p = np.array([120.0, 300.0, 50.0, 0.0])
    np.testing.assert_array_equal(coasting(p, np.array([0.0, 9.0, np.nan, 0.0])),
                                  [0.0, 300.0, 50.0, 0.0])
    assert coasting(p, None) is p
    # the online step passes floats: same rule, float result
    assert coasting(120.0, 0.0) == 0.0 and coasting(120.0, float('nan')) == 120.0
    assert isinstance(coasting(120.0, 9.0), float)


def test_ride_estimate_is_zero_while_the_recorded_cadence_is_zero(tmp_path, capsys):
    # the rider is towed (or sits in a bunch) for 10 minutes: speed held, cranks still
    r = flat_ride()
    tow = slice(900, 1500)
    r['p'][tow], r['cad'][tow] = 0.0, 0.0
    with_cad = ride_json(capsys, write(tmp_path / 'cad.fit', r), '--csv',
                         str(tmp_path / 'cad.csv'))
    no_cad = dict(r, cad=np.full(len(r['t']), np.nan))
    without = ride_json(capsys, write(tmp_path / 'nocad.fit', no_cad))
    # solo physics asks ~200 W there; with the cadence the estimate knows the cranks stood still
    assert without['power_comparison']['rmse_w'] > 60.0
    assert with_cad['power_comparison']['rmse_w'] < 15.0
    import csv
    rows = list(csv.DictReader(open(tmp_path / 'cad.csv')))
    est = np.array([float(x['cyclist_power_estimated_w']) for x in rows])
    t = np.array([float(x['t_s']) for x in rows])
    inside = (t > 905) & (t < 1495)
    assert np.all(est[inside] == 0.0) and np.mean(est[~inside]) > 100.0


def test_power_fit_with_the_pedalling_mask_recovers_cda_despite_towed_sections():
    r = flat_ride(n=3000)
    tow = slice(1000, 1800)
    p = r['p'].copy()
    p[tow] = 0.0
    ped = np.ones(len(p), dtype=bool)
    ped[tow] = False
    start = np.array([0.4, 0.004, 80.0, 0.976])
    good, rmse = fit_power(r['t'], r['v'], r['a'], r['slope'], p, start, pedalling=ped)
    bad, rmse_bad = fit_power(r['t'], r['v'], r['a'], r['slope'], p, start)
    assert good[0] == pytest.approx(CDA, rel=0.1) and rmse < 10.0
    assert abs(bad[0] - CDA) > 0.05 and rmse_bad > 3 * rmse


def test_runs_at_least_keeps_only_sustained_runs():
    m = np.array([1, 1, 0, 1, 1, 1, 0, 1, 0, 1, 1, 1, 1], dtype=bool)
    np.testing.assert_array_equal(runs_at_least(m, 3).astype(int),
                                  [0, 0, 0, 1, 1, 1, 0, 0, 0, 1, 1, 1, 1])


def test_solo_floor_is_the_hand_computed_minimum_resistance():
    # 12 m/s on the flat, steady: ½ ρ CdA v³ + C_rr m g v with 0.78 CdA, 0.8 C_rr of the bike, η 1
    def hand(cda, crr):
        return 0.5 * 1.2 * 0.78 * cda * 12.0 ** 3 + 0.8 * crr * 85.0 * G * 12.0
    one = (np.array([12.0]), np.array([0.0]), np.array([0.0]), 85.0)
    assert solo_floor_power(*one)[0] == pytest.approx(hand(0.32, 0.005))     # road default
    assert solo_floor_power(*one, 0.45, 0.015)[0] == pytest.approx(hand(0.45, 0.015))
    assert solo_floor_power(*one, pedalling=np.array([False]))[0] == 0.0


def test_bunch_section_is_reported_as_below_solo_with_a_warning(tmp_path, capsys):
    # 12 m/s; for 12 minutes the rider sits in a bunch (effective CdA 0.09 m²)
    r = flat_ride(v0=12.0)
    bunch = slice(600, 1320)
    r['p'][bunch] = crank_power((0.09, CRR, MASS, ETA), r['v'][bunch], r['a'][bunch],
                                r['slope'][bunch])
    s = ride_json(capsys, write(tmp_path / 'bunch.fit', r))
    d = s['power_comparison']['drafting']
    assert 18 <= d['below_solo_windows'] <= 25          # 24 windows in the bunch
    assert d['solo_rmse_w'] < 0.5 * s['power_comparison']['rmse_w']
    assert any('drafting' in w for w in s['warnings'])
    rc = cli.main(['ride', str(tmp_path / 'bunch.fit')])
    text = capsys.readouterr().out
    assert rc == 0 and 'warning: the meter reads below what a solo rider needs' in text
    assert f"{d['below_solo_windows']} windows below a solo rider's power" in text
    solo = ride_json(capsys, write(tmp_path / 'solo.fit', flat_ride(v0=12.0)))
    assert solo['power_comparison']['drafting']['below_solo_windows'] == 0
    assert not any('drafting' in w for w in solo['warnings'])


def test_below_solo_needs_a_sustained_run_not_one_window():
    t = np.arange(1.0, 301.0)
    dt = np.ones(300)
    floor = np.full(300, 300.0)
    meas = np.full(300, 290.0)
    meas[60:90] = 100.0                 # one 30 s window far below: a gust or a grade error
    _, low, use = below_solo_windows(t, dt, floor, meas)
    assert use.sum() == 10 and not low.any()
    meas[60:150] = 100.0                # three windows in a row: sustained
    _, low, _ = below_solo_windows(t, dt, floor, meas)
    assert low.sum() == 3


def test_altitude_step_across_a_pause_does_not_become_a_grade_before_it():
    # a 60 s recording gap in which the rider climbed 25 m while the recorded distance
    # advanced only 16 m (an export that dropped the samples): the flat road before and after
    # the gap must stay flat
    from nodes.rides.evaluate import prepare_ride
    from nodes.rides.readers import read_ride
    import tempfile
    from pathlib import Path
    r = flat_ride(n=1800, v0=7.0)
    r['z'] = np.full(1800, 100.0)
    keep = np.r_[0:900, 960:1800]
    r['z'][960:] += 25.0
    r['s'][960:] -= r['s'][960] - r['s'][899] - 16.0
    r = {k: (v[keep] if isinstance(v, np.ndarray) else v) for k, v in r.items()}
    with tempfile.TemporaryDirectory() as tmp:
        prep = prepare_ride(read_ride(write(Path(tmp) / 'gap.fit', r)))
    assert prep.notes['pauses'] == 1
    grade = np.tan(prep.slope_rad)
    assert np.max(np.abs(grade)) < 0.01          # a shared smoother bends to ~18 % here


def test_validation_table_counts_the_rides_that_meet_the_targets():
    from nodes.rides.validation import markdown
    base = dict(duration_min=60, distance_km=26.0, elevation_gain_m=300, bike_type='road',
                naive_rmse_w=60.0, naive_bias_w=-20.0, default_bias_w=5.0,
                fitted=dict(cda_m2=0.3, crr=0.005, mass_kg=80.0, altitude_lag_s=4.0),
                held_out_default_rmse_w=40.0)
    good = dict(base, default_rmse_w=30.0, ratio_to_naive=0.5, held_out_calibrated_rmse_w=20.0,
                below_solo_fraction=0.0)
    bunch = dict(base, default_rmse_w=70.0, ratio_to_naive=1.1, held_out_calibrated_rmse_w=50.0,
                 below_solo_fraction=0.12, solo_rmse_w=33.3)
    flat = dict(good, no_altitude=True)
    text = markdown([('A', good), ('B', bunch), ('C', flat), ('D', 'not available: x')], [])
    # the ride without altitude is counted apart (flat road assumed: not assessable)
    assert 'Default RMSE ≤ 0.75 × naive and < 45 W: 1 of 2 assessable rides' in text
    assert 'calibrated second half < 25 W: 1 of 2' in text
    assert 'Not assessable (1, not counted above): C: no altitude' in text
    assert 'On all 3 rides: 2 and 2.' in text
    # the floor (fit on the scored half itself) says on how many the 25 W target is reachable
    good['second_half_floor_rmse_w'] = 15.0
    bunch['second_half_floor_rmse_w'] = 45.0
    text2 = markdown([('A', good), ('B', bunch)], [])
    assert 'is below 25 W on 1 of them, and the calibration from the first half meets 25 W ' \
        'on 1 of those 1' in text2 and '| 15.0 |' in text2
    assert '| 12 (33.3) |' in text and '| no altitude |' in text
