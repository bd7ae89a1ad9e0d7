"""``vehicle-energy fit``: units, column detection, config fragments, plots, bad files."""
import json
import math
import re

import numpy as np
import pytest
import yaml

from energy_models import fitting
from energy_models.engine import Willans
from nodes.cli import cmd_fit
from nodes.cli.main import CliError, main

RPM = 2 * math.pi / 60


@pytest.mark.parametrize('unit,value,si', [
    ('rpm', 60.0, 2 * math.pi), ('km/h', 36.0, 10.0), ('mph', 1.0, 0.44704),
    ('kW', 2.5, 2500.0), ('hp', 1.0, 745.699872), ('g/s', 2.0, 2e-3),
    ('kg/h', 3.6, 1e-3), ('L/h', 3.6, 1e-6), ('lbf', 1.0, 4.44822),
    ('lbft', 1.0, 1.35581795), ('%', 95.0, 0.95), ('min', 2.0, 120.0), ('Nm', 7.0, 7.0)])
def test_unit_conversions(unit, value, si):
    f, off, _ = cmd_fit.unit_factor(unit)
    assert value * f + off == pytest.approx(si)


def test_header_parsing_and_unit_mismatch():
    assert cmd_fit.split_header('speed [rpm]') == ('speed', 'rpm')
    assert cmd_fit.split_header('Torque (Nm)') == ('torque', 'Nm')
    base, unit = cmd_fit.split_header('fuel_g_s')
    assert base == 'fuel' and cmd_fit.unit_factor(unit)[0] == pytest.approx(1e-3)
    assert cmd_fit.split_header('speed_kmh') == ('speed', 'kmh')
    assert cmd_fit.split_header('time_s') == ('time', 's')
    assert cmd_fit.split_header('engine_speed') == ('engine_speed', None)
    with pytest.raises(CliError, match='expected a unit of'):
        cmd_fit.unit_factor('km/h', 'rad/s')
    with pytest.raises(CliError, match='unknown unit'):
        cmd_fit.unit_factor('furlong/fortnight')
    table = {'rpm': np.array([60.0]), 'engine_rpm': np.array([120.0])}
    assert cmd_fit.pick(table, 'speed')[0][0] == pytest.approx(2 * math.pi)
    assert cmd_fit.pick({'engine_rpm': np.array([60.0])}, 'speed')[2] == 'rpm'
    units = cmd_fit.parse_units(['speed=rpm,fuel_rate=kg/h'])
    assert units == {'speed': 'rpm', 'fuel_rate': 'kg/h'}
    with pytest.raises(CliError, match='unknown role'):
        cmd_fit.parse_units(['rpm=speed'])


def _write_map(path, convex=True, sep=','):
    will = Willans(32.8, 0.0682, 2.45, 3e-4, 0.0)
    lines = [sep.join(['n [rpm]', 'torque [lbft]', 'fuel_rate [kg/h]'])]
    for rpm in range(1000, 6001, 500):
        for t in np.linspace(5.0, 200.0, 12):
            pf = float(will.fuel_power(t, rpm * RPM))
            if convex and t > 160:
                pf *= 1.0 + 0.004 * (t - 160)
            lines.append(sep.join(f'{x:.9g}' for x in (rpm, t / 1.35581795,
                                                       pf / 42.6e6 * 3600.0)))
    lines.append(sep.join(['nan', '1', '1']))
    path.write_text('\n'.join(lines) + '\n')


def test_fit_engine_cli_json_fragment_and_plot(tmp_path, capsys):
    f = tmp_path / 'map.csv'
    _write_map(f)
    png = tmp_path / 'willans.png'
    frag = tmp_path / 'engine.yaml'
    assert main(['fit', 'engine', str(f), '--json', '--plot', str(png), '--out', str(frag),
                 '--full-load', 'none', '--terms', '4']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['coefficients']['engine.k_e2'] == pytest.approx(2.45, rel=1e-3)
    assert out['coefficients']['engine.k_e4'] == 0.0
    above = int(np.sum(np.linspace(5.0, 200.0, 12) > 160.0))
    assert out['n_excluded'] == 11 * above                # the convex points above 160 N·m
    assert out['rmse_unit'] == 'W' and out['r2'] > 0.9999
    assert len(out['excluded_points']) == out['n_excluded']
    assert all(p['torque_nm'] > 160 for p in out['excluded_points'])
    t_eta = out['t_eta_nm_by_rpm']
    assert set(t_eta) == {str(r) for r in range(1000, 6001, 500)}
    assert all(140 < t < 165 for t in t_eta.values())      # the grid torque next to 160
    doc = yaml.safe_load(frag.read_text())
    assert doc['/**']['ros__parameters']['engine']['k_e0'] == pytest.approx(32.8, rel=1e-3)
    assert png.stat().st_size > 1000
    # the fragment is a valid vehicle file piece: paste it over a bundled config
    from nodes.common.config import load_config
    sets = [f'engine.{k}={v}' for k, v in doc['/**']['ros__parameters']['engine'].items()]
    cfg = load_config('icev_compact', sets)
    assert cfg['engine.k_e2'] == pytest.approx(2.45, rel=1e-3)


def test_fit_engine_from_a_bsfc_map(tmp_path, capsys):
    will = Willans(30.0, 0.06, 2.5, 0.0, 0.0)
    rows = ['speed_rpm,torque_nm,bsfc_g_kwh']
    for rpm in (1000, 2000, 3000, 4000):
        for t in (20.0, 60.0, 100.0, 140.0):
            pf = float(will.fuel_power(t, rpm * RPM))
            rows.append(f'{rpm},{t},{pf / 42.6e6 * 1e3 / (t * rpm * RPM / 3.6e6):.9f}')
    f = tmp_path / 'bsfc.csv'
    f.write_text('\n'.join(rows))
    assert main(['fit', 'engine', str(f), '--json', '--terms', '3', '--full-load', 'none']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['coefficients']['engine.k_e2'] == pytest.approx(2.5, rel=1e-6)
    assert any('BSFC' in n for n in out['notes'])


def test_fit_motor_and_roadload_cli(tmp_path, capsys):
    from energy_models.motor import QuadraticMotor
    m = QuadraticMotor((200.0, 0.5, 0.001, 1.0, 0.0775, 0.0, 0.0), 254.0, 315.0, 1088.0)
    rows = ['speed;torque;power [kW]']
    for w in np.linspace(50, 1000, 12):
        for t in np.linspace(-1, 1, 9) * float(m.max_torque(w)):
            rows.append(f'{w:.6f};{t:.6f};{float(m.electric_power(t, w)) / 1e3:.9f}')
    f = tmp_path / 'motor.csv'
    f.write_text('\n'.join(rows))
    assert main(['fit', 'motor', str(f), '--terms', '5']) == 0
    text = capsys.readouterr().out
    assert 'k_m4: 0.0775' in text and 'R² = 1.0000' in text
    t = np.arange(0.0, 100.0, 1.0)
    v = fitting.coastdown_speed(t, 30.0, 140.0, 1.5, 0.38, 1448.0)
    f = tmp_path / 'cd.csv'
    f.write_text('time [s],speed [mph]\n' + '\n'.join(
        f'{a},{b / 0.44704:.9f}' for a, b in zip(t, v)))
    assert main(['fit', 'roadload', str(f), '--config', 'icev_compact', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['coefficients']['road_load.c0_n'] == pytest.approx(140.0, rel=1e-4)
    assert out['epa_equivalent']['c_lbf_per_mph2'] == pytest.approx(
        0.38 * 0.44704 ** 2 / 4.44822, rel=1e-4)


def test_fit_errors_are_one_line_messages(tmp_path, capsys):
    f = tmp_path / 'few.csv'
    f.write_text('speed [rpm],torque [Nm],fuel_power [W]\n1000,10,5000\n2000,20,9000\n')
    assert main(['fit', 'engine', str(f)]) == 2
    err = capsys.readouterr().err
    assert 'usable point' in err and 'at least' in err
    f.write_text('rpm,load\n1000,10\n2000,20\n')
    assert main(['fit', 'engine', str(f)]) == 2
    assert 'no torque column' in capsys.readouterr().err
    f.write_text('time,speed\n0,10\n1,9\n2,8\n')
    assert main(['fit', 'roadload', str(f)]) == 2
    assert 'mass' in capsys.readouterr().err
    assert main(['fit', 'trip', str(f)]) == 2
    assert '--config' in capsys.readouterr().err


def test_fit_trip_cli_refines_and_holds_out(tmp_path, capsys):
    from energy_models import build_powertrain, simulate
    from nodes.common.config import load_config
    from nodes.common.cycles import load_cycle
    _, t, v, slope = load_cycle('udds')
    truth = load_config('icev_compact', ['engine.aux_power_w=900'])
    o = simulate(build_powertrain(truth), t, v, slope).outputs
    pf = np.concatenate([[o['fuel_power_w'][0]], o['fuel_power_w']])
    f = tmp_path / 'trip.csv'
    f.write_text('time_s,speed_kmh,fuel_rate_g_s\n' + '\n'.join(
        f'{a},{b * 3.6:.6f},{p / 42.6e6 * 1e3:.9f}' for a, b, p in zip(t, v, pf)))
    assert main(['fit', 'trip', str(f), '--config', 'icev_compact', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['coefficients']['engine.aux_power_w'] == pytest.approx(900.0, rel=0.05)
    assert abs(out['report']['held_out']['energy_error_fitted']) < 0.005


def test_fit_trip_from_a_rosbag(tmp_path, capsys):
    pytest.importorskip('rosbags')
    from energy_models import build_powertrain, simulate
    from nodes.bags.bag_io import BagWriter, encode_float64, seconds_to_ns
    from nodes.common.config import load_config
    from nodes.common.cycles import load_cycle
    _, t, v, slope = load_cycle('udds')
    truth = load_config('icev_compact', ['engine.aux_power_w=700'])
    o = simulate(build_powertrain(truth), t, v, slope).outputs
    pf = np.concatenate([[o['fuel_power_w'][0]], o['fuel_power_w']])
    bag = tmp_path / 'trip_bag'
    t_ns = seconds_to_ns(t + 100.0)
    with BagWriter(bag) as w:
        w.write_series([('powertrain/fuel_power', 'std_msgs/msg/Float64', t_ns,
                         encode_float64(pf)),
                        ('vehicle/speed', 'std_msgs/msg/Float64', t_ns, encode_float64(v))])
    assert main(['fit', 'trip', str(bag), '--config', 'icev_compact', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['coefficients']['engine.aux_power_w'] == pytest.approx(700.0, rel=0.05)
    assert out['scales']['c0_scale'] == pytest.approx(1.0, abs=0.03)


def test_fit_tests_recovers_a_known_factor_from_measured_tests(tmp_path, capsys):
    """The 'measured' tests are the model's own fuel / 1.1: the factor is 1.1 (hand check)."""
    from energy_models import build_powertrain, simulate
    from nodes.common.config import load_config
    from nodes.common.cycles import load_cycle
    cfg_path = 'config/generic_sedan_epa.yaml'
    pt = build_powertrain(load_config(cfg_path))
    model = {}
    for name in ('udds', 'hwfet'):
        _, t, v, s = load_cycle(name)
        model[name] = simulate(pt, t, v, s).summary['fuel_l_per_100km']
    # a trace of its own next to the tests file (the HWFET as a CSV), and mpg for the city
    _, t, v, _ = load_cycle('hwfet')
    (tmp_path / 'road.csv').write_text('time_s,speed_mps\n' + ''.join(
        f'{a},{b}\n' for a, b in zip(t, v)))
    tests = tmp_path / 'tests.csv'
    tests.write_text('cycle,mpg\n'
                     f"udds,{cmd_fit.MPG_L_PER_100KM / (model['udds'] / 1.1)}\n"
                     f"road.csv,{cmd_fit.MPG_L_PER_100KM / (model['hwfet'] / 1.1)}\n")
    out = tmp_path / 'frag.yaml'
    assert main(['fit', 'tests', str(tests), '-c', cfg_path, '--json', '--out', str(out),
                 '--plot', str(tmp_path / 'tests.png')]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res['coefficients']['engine.efficiency_factor'] == pytest.approx(1.1, rel=1e-4)
    assert res['rmse'] < 1e-3 and res['rmse_unit'] == 'L/100 km' and res['n_used'] == 2
    assert [r['test'] for r in res['tests']] == ['udds', 'road.csv']
    frag = yaml.safe_load(out.read_text())['/**']['ros__parameters']
    assert frag['engine']['efficiency_factor'] == pytest.approx(1.1, rel=1e-4)
    assert (tmp_path / 'tests.png').stat().st_size > 0
    # the calibrated config gives the measured fuel
    cal = build_powertrain(load_config(cfg_path, ['engine.efficiency_factor=1.1']))
    _, t, v, s = load_cycle('udds')
    assert simulate(cal, t, v, s).summary['fuel_l_per_100km'] == pytest.approx(
        model['udds'] / 1.1, rel=1e-6)


@pytest.mark.parametrize('body,config,match', [
    ('cycle,fuel_l_per_100km\nudds,7\n', None, 'give the vehicle --config'),
    ('cycle,fuel_l_per_100km\nudds,7\n', 'config/bev_compact.yaml', 'powertrain icev'),
    ('cycle,fuel_l_per_100km\nudds,x\n', 'config/generic_sedan_epa.yaml', 'row 2: .* number'),
    ('cycle,fuel_l_per_100km\nudds,-3\n', 'config/generic_sedan_epa.yaml', 'row 2: .* > 0'),
    ('cycle,fuel_l_per_100km\nnowhere,7\n', 'config/generic_sedan_epa.yaml',
     'row 2: cycle .nowhere.: not a bundled cycle'),
    ('cycle,speed\nudds,7\n', 'config/generic_sedan_epa.yaml', 'no measured fuel column'),
    ('fuel_l_per_100km\n7\n', 'config/generic_sedan_epa.yaml', 'needs a header with cycle'),
    ('cycle,fuel_l_per_100km\nudds,1.0\n', 'config/generic_sedan_epa.yaml',
     'efficiency factor .* outside'),
])
def test_fit_tests_bad_input_is_one_line(tmp_path, capsys, body, config, match):
    path = tmp_path / 'tests.csv'
    path.write_text(body)
    argv = ['fit', 'tests', str(path)] + (['-c', config] if config else [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert re.search(match, err), err
