"""EPA validation terms: the trace driven (J2951), 48 V mild hybrids, family calibration (W10).

Hand calculations: the inertial work of a cycle scales with the driven inertia factor; the
efficiency factor divides the fuel exactly; the family fit recovers a known factor from a
small table written in tmp_path.
"""
import csv
from pathlib import Path

import numpy as np
import pytest

from energy_models import build_powertrain, simulate, validate_config
from energy_models.params import ConfigError
from nodes.validation import engine_specs, epa, family, rawlist, testlist

ROOT = Path(__file__).resolve().parents[1]


def _row(**kw):
    row = dict(epa.load_rows()[0])
    row.update(kw)
    return row


def test_drive_quality_columns_join_per_group():
    mk = rawlist
    base = {'Represented Test Veh Make': 'MAKE', 'Represented Test Veh Model': 'Sedan',
            'Test Vehicle ID': 'A1', 'Test Veh Configuration #': '1',
            'Test Veh Displacement (L)': '2.0', 'Rated Horsepower': '150',
            '# of Cylinders and Rotors': '4', 'Tested Transmission Type Code': 'A',
            '# of Gears': '6', 'Transmission Lockup?': 'Y', 'Drive System Code': 'F',
            'Equivalent Test Weight (lbs.)': '3500', 'Axle Ratio': '3.5', 'N/V Ratio': '28',
            'Target Coef A (lbf)': '30', 'Target Coef B (lbf/mph)': '0.2',
            'Target Coef C (lbf/mph**2)': '0.02', 'Vehicle Type': 'Car',
            'Test Fuel Type Description': 'Tier 2 Cert Gasoline',
            'Analytically Derived FE?': 'No', 'FE Bag 1': '28', 'FE Bag 2': '30',
            'FE Bag 3': '33'}

    def test(cat, iwr, ascr='1.0', eer=''):
        proc = 'Federal fuel 2-day exhaust (w/can load)' if cat == 'FTP' else 'HWFE'
        return dict(base, **{'Test Category': cat, 'Test Procedure Description': proc,
                             'RND_ADJ_FE': '30', 'DT-Inertia Work Ratio Rating': iwr,
                             'DT-Absolute Speed Change Ratg': ascr,
                             'DT-Energy Economy Rating': eer})
    out = mk.select_gasoline([test('FTP', '2.0'), test('FTP', '4.0'), test('FTP', '99.99'),
                              test('HWY', '99.99', '99.99'), test('HWY', '', '')]).rows
    assert len(out) == 1
    r = out[0]
    assert float(r['ftp_iwr_pct']) == pytest.approx(3.0)      # mean of 2 and 4; 99.99 = none
    assert float(r['ftp_ascr_pct']) == pytest.approx(1.0)
    assert r['ftp_eer_pct'] == '' and r['hwfe_iwr_pct'] == '' and r['hwfe_ascr_pct'] == ''
    shipped = epa.load_rows()
    assert all(k in shipped[0] for k in mk.DRIVE_COLUMNS)
    assert sum(1 for x in shipped if x['ftp_iwr_pct']) > 900


def test_driven_inertia_scales_the_inertial_work_of_the_cycle():
    row = _row(ftp_iwr_pct='4.0000', hwfe_iwr_pct='')
    assert epa.driven_inertia_factor(row, 'udds') == pytest.approx(1.04)
    assert epa.driven_inertia_factor(row, 'hwfet') == 1.0                # not given
    off = epa.VehicleConstants(drive_quality_share=0.0)
    assert epa.driven_inertia_factor(row, 'udds', off) == 1.0
    cfg = validate_config(epa.vehicle_values(row))
    base, driven = build_powertrain(cfg), build_powertrain(epa.driven_config(cfg, 1.04))
    m_t = cfg['vehicle.mass_kg'] + cfg['vehicle.rotating_mass_kg']
    assert driven.road.inertial_mass_kg == pytest.approx(1.04 * m_t)
    # hand calculation: IW = Σ m_t max(a, 0) v Δt over the UDDS scales by the factor
    t, v, _ = testlist.cycle('udds')
    a = np.diff(v) / np.diff(t)
    vm = 0.5 * (v[1:] + v[:-1])
    iw = np.sum(np.maximum(a, 0) * vm * np.diff(t))
    assert driven.road.inertial_mass_kg * iw == pytest.approx(1.04 * m_t * iw)
    # energy balance: the extra fuel pays at most the extra inertial work through a ~0.9
    # drivetrain at the Willans slope (e ~ 0.35-0.45), and at least part of it (some of the
    # extra kinetic energy is spent on the road load while coasting instead of in the brakes)
    outs = [simulate(pt, t, v, np.zeros_like(t)).outputs for pt in (base, driven)]
    fuel = [np.sum(o['fuel_power_w'] * o['dt_s']) for o in outs]
    extra_work = 0.04 * m_t * iw
    assert 0.3 < extra_work / 0.9 / (fuel[1] - fuel[0]) < 0.7
    p0 = epa.predict(row, off)
    p1 = epa.predict(row)
    assert p1['udds'] < p0['udds'] and p1['hwfet'] == pytest.approx(p0['hwfet'])


def test_mild_hybrid_from_the_spec_table_stops_at_every_stop():
    table = engine_specs.load_table()
    rows = epa.load_rows()
    eat = [r for r in rows
           if engine_specs.engine_spec(r, table).get('aspiration') == 'electric-assist-turbo']
    assert len(eat) == 13
    for r in eat[:3]:
        assert engine_specs.mild_hybrid(engine_specs.engine_spec(r, table))
        v = epa.vehicle_values(r)
        assert v['engine.stop_start'] and v['engine.stop_start_share'] == 1.0
    assert engine_specs.mild_hybrid({'engine': 'M256 3.0 I6 turbo with 48V EQ Boost ISG',
                                     'aspiration': ''})
    assert not engine_specs.mild_hybrid({'engine': 'Pentastar 3.6 V6', 'aspiration': 'natural'})
    assert not engine_specs.mild_hybrid({})
    plain = next(r for r in rows if not engine_specs.mild_hybrid(
        engine_specs.engine_spec(r, table)) and not epa.mild_hybrid(r))
    assert epa.vehicle_values(plain)['engine.stop_start_share'] == pytest.approx(
        epa.VehicleConstants().stop_start_share)


def test_efficiency_factor_divides_the_fuel_exactly():
    row = epa.load_rows()[0]
    values = epa.vehicle_values(row)
    t, v, slope = testlist.cycle('udds')
    fuel = []
    for f in (1.0, 1.25):
        pt = build_powertrain(validate_config(dict(values, **{'engine.efficiency_factor': f})))
        o = simulate(pt, t, v, slope).outputs
        fuel.append(np.sum(o['fuel_power_w'] * o['dt_s']))
    assert fuel[1] == pytest.approx(fuel[0] / 1.25, rel=1e-9)
    with pytest.raises(ConfigError, match='engine.efficiency_factor'):
        validate_config(dict(values, **{'engine.efficiency_factor': 3.0}))


def test_fit_efficiency_factor_hand_calculation_and_bad_input():
    # predicted 10 and 12, measured 8 and 10: ln f = (ln 1.25 + ln 1.2) / 2
    assert family.fit_efficiency_factor([10, 12], [8, 10]) == pytest.approx(
        np.sqrt(1.25 * 1.2))
    assert family.config_fragment(1.1) == {'engine': {'efficiency_factor': 1.1}}
    for p, m in (([], []), ([1, 2], [1]), ([1, -2], [1, 2]), ([1, np.nan], [1, 1]),
                 ([10], [1])):
        with pytest.raises(ValueError):
            family.fit_efficiency_factor(p, m)


def test_family_calibration_recovers_a_known_factor(tmp_path):
    """A small list in tmp_path whose 'measured' tests are a family's true efficiency."""
    src = epa.load_rows()
    table = engine_specs.load_table()
    camry = [r for r in src if 'CAMRY' in r['model'].upper() and r['displacement_l'] == '2.487']
    other = next(r for r in src if r['make'] == 'Porsche')
    rows = camry[:4] + [other, dict(other)]
    true = 1.08                                   # the family's real efficiency over the map
    records = []
    for i, r in enumerate(rows):
        p = {'udds': 30.0 + i, 'hwfet': 40.0 + i}    # the spec-only prediction [mpg]
        f = true if r in camry else 1.0
        records.append({'split': 'training' if i % 2 == 0 else 'held-out',
                        **{f'{c}_pred': p[c] for c in p},
                        **{f'{c}_meas': p[c] * f for c in p},
                        **{f'{c}_err': 1 / f - 1 for c in p}})
    path = tmp_path / 'list.csv'
    with open(path, 'w', newline='') as fh:
        w = csv.DictWriter(fh, list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    rows = testlist.load_rows(path)
    factors = family.family_factors(rows, records, table)
    key = family.family_key(rows[0], table)
    assert key == family.family_key(rows[1], table) != family.family_key(rows[4], table)
    assert factors[key] == (pytest.approx(true), 2)       # training rows 0 and 2 only
    cal = family.calibrated_records(rows, records, table)
    for r in cal[:4]:
        assert r['family_sibling'] and abs(r['udds_err']) < 1e-12 and abs(r['hwfet_err']) < 1e-12
    assert cal[5]['family_sibling'] and cal[5]['family_factor'] == pytest.approx(1.0)
    s = family.summary(cal)
    assert s['held_out_sibling'][1] == 3 and s['held_out_no_sibling'][1] == 0


def test_top_gear_nv_from_siblings_of_one_gearbox():
    def row(model, nv, axle='3.56'):
        return {'make': 'Porsche', 'model': model, 'displacement_l': '3.000', 'cylinders': '6',
                'transmission_code': 'M', 'gears': '7', 'axle_ratio': axle, 'nv_ratio': nv}
    rows = [row('GTS', '27.2'), row('S', '41.3'), row('S wide tyres', '29.0'),
            row('other axle', '41.3', '3.89')]
    assert epa.top_gear_nv(rows[1], rows) == 27.2         # 41.3 > 1.3 x 27.2: another gear
    assert epa.top_gear_nv(rows[2], rows) == 29.0         # within tyre radii: its own
    assert epa.top_gear_nv(rows[3], rows) == 41.3         # other axle: other group
    assert epa.top_gear_nv({'nv_ratio': '30'}, rows) == 30.0    # no group columns: its own
    shipped = [r for r in epa.load_rows() if r['model'] == '911 Carrera S'
               and r['transmission_code'] == 'M']
    assert shipped and epa.vehicle_values(shipped[0])['gearbox.nv_ratio_rpm_per_mph'] == 27.2


def test_calibrate_vehicle_on_its_own_tests_returns_a_working_fragment():
    values = epa.vehicle_values(epa.load_rows()[0])
    pt = build_powertrain(validate_config(values))
    t, v, s = testlist.cycle('hwfet')
    hwy = simulate(pt, t, v, s).summary['fuel_l_per_100km']
    city = simulate(pt, *testlist.cycle('udds')).summary['fuel_l_per_100km']
    # the real car uses 10 % less fuel than the model on both tests: factor 1.1
    tests = [{'cycle': 'udds', 'fuel_l_per_100km': city / 1.1},
             {'t_s': t, 'speed_mps': v, 'fuel_l_per_100km': hwy / 1.1}]
    fragment, rep = family.calibrate_vehicle(values, tests)
    f = fragment['engine']['efficiency_factor']
    assert f == pytest.approx(1.1, rel=1e-4)
    calibrated = dict(values, **{'engine.efficiency_factor': f})
    got = simulate(build_powertrain(validate_config(calibrated)), t, v, s).summary
    assert got['fuel_l_per_100km'] == pytest.approx(hwy / 1.1, rel=1e-4)
    assert [round(c / m, 4) for _, m, c in rep] == [1.0, 1.0]
    with pytest.raises(ValueError, match='test 0'):
        family.calibrate_vehicle(values, [{'fuel_l_per_100km': 8.0}])


def test_starter_generator_saving_hand_calculation():
    from energy_models.engine import (MODE_CUTOFF, MODE_OFF, MODE_TRACTION,
                                      starter_generator_fuel_saving_j,
                                      willans_inverse_efficiency)
    eng = build_powertrain(validate_config(epa.vehicle_values(epa.load_rows()[0]))).engine
    assert eng.aux_power_w == pytest.approx(600.0)
    w = 200.0
    inv_e = willans_inverse_efficiency(w, eng.willans.k_e2, eng.willans.k_e3, eng.willans.k_e4)
    # 10 s braking (cut-off), 20 s standing engine off, 100 s running at ω = 200 rad/s
    mode = np.array([MODE_CUTOFF] * 10 + [MODE_OFF] * 20 + [MODE_TRACTION] * 100)
    speed = np.r_[np.full(10, 10.0), np.zeros(20), np.full(100, 10.0)]
    omega = np.r_[np.full(10, w), np.zeros(20), np.full(100, w)]
    dt = np.ones(130)

    def saving(brake_w):
        brake = np.r_[np.full(10, brake_w), np.zeros(120)]
        return starter_generator_fuel_saving_j(brake, dt, mode, speed, omega, eng, 0.9,
                                               12e3, 0.8)
    # 20 kW: min(0.9 * 20, 12) kW * 10 s * 0.8 = 96 kJ stored; 12 kJ feed the stop;
    # 84 kJ > 60 kJ of running accessories: all of their fuel, 60 kJ / e(ω)
    assert saving(20e3) == pytest.approx(60e3 * inv_e)
    # 2 kW: 0.8 * 1.8 kW * 10 s = 14.4 kJ; 2.4 kJ left after the stop: 4 % of 60 kJ
    assert saving(2e3) == pytest.approx(0.04 * 60e3 * inv_e)
    assert saving(1e3) == 0.0                          # 7.2 kJ: not even the stop


def test_mild_hybrid_recovery_in_the_validation():
    table = engine_specs.load_table()
    row = next(r for r in epa.load_rows() if r['model'] == 'E 450 4MATIC')
    assert epa.is_mild_hybrid(row) and not epa.mild_hybrid(row)      # the table names it
    import dataclasses
    off = dataclasses.replace(epa.VehicleConstants(), starter_generator_power_w=0.0)
    p, p0 = epa.predict(row), epa.predict(row, off)
    assert p['udds'] > 1.03 * p0['udds']                  # the city recovers braking energy
    assert p['hwfet'] > p0['hwfet']
    plain = next(r for r in epa.load_rows() if not epa.is_mild_hybrid(r))
    assert epa.predict(plain) == epa.predict(plain, off)
    assert engine_specs.engine_spec(row, table)


def test_validate_epa_cli_family_calibration(capsys):
    import json
    from nodes.cli.main import main
    assert main(['validate', 'epa', '--limit', '30', '--no-specs', '--json',
                 '--family-calibration']) == 0
    s = json.loads(capsys.readouterr().out)
    fam = s['family_calibration']
    assert fam['held_out']['n'] == 15 and fam['all']['n'] == 30
    assert fam['held_out_sibling']['n'] + fam['held_out_no_sibling']['n'] == 15
    assert fam['all']['mean_abs'] < s['both']['mean_abs']     # in-sample rows calibrated
    assert main(['validate', 'epa', '--limit', '30', '--no-specs',
                 '--family-calibration']) == 0
    assert 'not specs' in capsys.readouterr().out


def _records_by_hand(rows, errs):
    """Records of rows with given (city, highway) errors, even rows training."""
    out = []
    for i, (r, (c, h)) in enumerate(zip(rows, errs)):
        out.append({'split': 'training' if i % 2 == 0 else 'held-out',
                    'udds_pred': 30.0 * (1 + c), 'udds_meas': 30.0, 'udds_err': c,
                    'hwfet_pred': 40.0 * (1 + h), 'hwfet_meas': 40.0, 'hwfet_err': h})
    return out


def test_engine_factor_table_round_trip_and_carried_to_another_list(tmp_path):
    table = engine_specs.load_table()
    src = epa.load_rows()
    camry = [r for r in src if 'CAMRY' in r['model'].upper() and r['displacement_l'] == '2.487']
    other = next(r for r in src if r['make'] == 'Porsche')
    unlisted = dict(other, make='NOBODY', displacement_l='1.234')     # no spec line
    rows = camry[:2] + [other, unlisted]
    recs = _records_by_hand(rows, [(0.08, 0.08), (0.0, 0.0), (-0.1, -0.1), (0.05, 0.05)])
    lines = family.factor_table_lines(rows, recs, table)          # all splits
    assert [ln['kind'] for ln in lines] == ['engine', 'line', 'line']    # NOBODY first
    path = tmp_path / 'factors.csv'
    family.write_factor_table(path, lines)
    with pytest.raises(FileExistsError):
        family.write_factor_table(path, lines)                    # never overwritten
    back = family.load_factor_table(path)
    key = family.family_key(camry[0], table)
    # the two Camrys: fuel per distance ratios 1/1.08 and 1 on both cycles
    assert back[key] == (pytest.approx(1 / 1.08 ** 0.5, abs=1e-4), 2)
    assert back[family.family_key(unlisted, table)][1] == 1
    # another year's list: a new configuration of the same engine gets the factor
    new = dict(camry[0], model='Camry XSE', configuration='9')
    cal = family.calibrated_records([new], _records_by_hand([new], [(0.04, 0.04)]), table,
                                    back)[0]
    assert cal['family_sibling']
    assert cal['udds_err'] == pytest.approx(1.04 * back[key][0] - 1)


def test_engine_factor_table_rejects_bad_lines(tmp_path):
    from energy_models.params import ConfigError
    head = ','.join(family.FACTOR_COLUMNS)
    good = 'line,TOYOTA,,2.5,4,,,A25A,1.02,3'
    for body, match in ((good.replace('line,', 'bogus,'), 'kind'),
                        (good.replace('1.02', '2.5'), 'efficiency_factor'),
                        (good.replace('1.02', 'x'), 'not a number'),
                        (good.replace('TOYOTA', ''), 'make and displacement_l'),
                        (good + '\n' + good, 'the same family as an earlier line')):
        path = tmp_path / 'bad.csv'
        path.write_text(head + '\n' + body + '\n')
        with pytest.raises(ConfigError, match=match) as info:
            family.load_factor_table(path)
        assert 'bad.csv line' in str(info.value)
    path.write_text('kind,make\nline,TOYOTA\n')
    with pytest.raises(ConfigError, match='missing columns'):
        family.load_factor_table(path)


def test_shipped_engine_factors_are_those_of_the_shipped_model():
    """The shipped table is the fit of the current model on every 2022 vehicle.

    Fails when the model changed and config/validation/engine_factors.csv was not rebuilt
    (`vehicle-energy validate epa --write-engine-factors NEW.csv`, then replace it).
    """
    from nodes.validation import report
    rows = epa.load_rows()
    table = epa.spec_table()
    recs = report.epa_records(rows, table)
    fit = family.family_factors(rows, recs, table, ('training', 'held-out'))
    shipped = family.load_factor_table()
    assert set(shipped) == set(fit)
    assert max(abs(shipped[k][0] - fit[k][0]) for k in fit) < 6e-5        # 4 decimals
    assert all(shipped[k][1] == fit[k][1] for k in fit)
    # fitted on the training half and applied through a table, the held-out figures are
    # the family calibration's
    half = family.factor_table_lines(rows, recs, table, ('training',))
    cal_t = family.calibrated_records(rows, recs, table, _as_factors(half))
    cal = family.calibrated_records(rows, recs, table)
    held = [i for i, r in enumerate(recs) if r['split'] == 'held-out']
    assert [cal_t[i]['family_sibling'] for i in held] == [cal[i]['family_sibling'] for i in held]
    assert max(abs(cal_t[i]['udds_err'] - cal[i]['udds_err']) for i in held) < 1e-4


def _as_factors(lines):
    """The factors of table lines as read back from a file."""
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / 'f.csv'
        family.write_factor_table(path, lines)
        return family.load_factor_table(path)


def test_validate_epa_cli_engine_factors(tmp_path, capsys):
    import json
    from nodes.cli.main import main
    out = tmp_path / 'f.csv'
    assert main(['validate', 'epa', '--limit', '40', '--json', '--write-engine-factors',
                 str(out), '--engine-factors', str(out)]) == 0
    f = json.loads(capsys.readouterr().out)['engine_factors']
    assert f['written']['families'] == len(family.load_factor_table(out))
    assert f['joined'] == f['vehicles'] == 40 and not f['in_sample']
    assert f['joined_after'] < f['joined_before']          # in-sample on its own list
    assert main(['validate', 'epa', '--limit', '40', '--write-engine-factors', str(out)]) == 2
    assert 'exists; not overwritten' in capsys.readouterr().err
    assert main(['validate', 'epa', '--limit', '5', '--no-specs', '--engine-factors']) == 2
    assert 'drop --no-specs' in capsys.readouterr().err
    assert main(['validate', 'epa', '--limit', '5', '--engine-factors',
                 str(tmp_path / 'none.csv')]) == 2
    assert 'no such file' in capsys.readouterr().err
    assert main(['validate', 'epa', '--limit', '6', '--engine-factors']) == 0
    text = capsys.readouterr().out
    assert 'in-sample: fitted on this list' in text and '6 of 6 vehicles joined' in text
