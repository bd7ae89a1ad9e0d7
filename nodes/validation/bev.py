"""Predict the EPA charge-depleting UDDS and HWFET energy of every BEV in the shipped subset.

For each vehicle of ``config/validation/epa_2022_bev.csv`` (EPA 2022 Test Car List, see that
folder's README) a config is built from the list's columns alone (:func:`vehicle_values`):

- road load: the target coast-down coefficients A/B/C (``road_load.model: epa``),
- mass: the equivalent test weight plus a rotating allowance (:class:`BevConstants`),
- reduction: from the N/V ratio (motor rpm per mph), so the motor speed is the list's;
  without a usable N/V (999.9) from the axle ratio, or 9 when neither is given,
- motor: ``motor.model: generic`` from the rated power, with the base speed of the
  launch-adhesion rule (:func:`energy_models.generic.motor_base_speed`), the maximum speed
  at :data:`TOP_SPEED_MPH`; an all-wheel drive (drive A, 4, P) as two machines, the
  primary with :attr:`BevConstants.primary_share` of the power, driving alone at light load
  while the other coasts unexcited ((2.36b); :func:`machines`; the list does not count
  motors beyond the drive code); machine types, inverter and a secondary disconnect from
  the manufacturers' descriptions in ``config/validation/bev_machine_types.csv``
  (:func:`machine_spec`; unknown: PM on IGBT), the drivetrain efficiency of a two-speed
  gearbox from the list's gears,
- battery: ``battery.chemistry: nmc`` at 400 V, energy by the size rule
  (:data:`BATTERY_KWH_PER_KG` of test mass; the list does not give it).

Rows that are not comparable are excluded with their reason (:data:`EXCLUDED`,
:func:`comparable`) and counted in the report; a rated power below
:data:`MIN_POWER_W_PER_KG` of test mass is not a traction rating and is replaced by the
power rule (:func:`rated_power_w`).

Energy from the wall = the net chemical energy of the cycle recharged through the battery
resistance and the on-board charger (:func:`energy_models.battery.wall_energy_j`, (C1)),
per distance, compared with the list's AC recharge energy per distance (kWh/100 mi).

``--tune`` fits the constants of :data:`TUNED` on the even rows (training half) by bounded
golden-section coordinate search on the mean |error| and reports the odd rows (held out).

Usage: ``.venv/bin/python bench/validate_bev.py [--tune] [--limit N]``
"""
import argparse
import dataclasses
import math
import re
import sys

import numpy as np

from energy_models import build_powertrain, generic, simulate, validate_config
from energy_models.battery import wall_energy_j
from energy_models.constants import LB_KG
from energy_models.fitting import coordinate_search
from energy_models.params import ConfigError
from nodes.common.config import share_dir
from nodes.validation import testlist
from nodes.validation.testlist import number

DATA = share_dir() / 'config' / 'validation' / 'epa_2022_bev.csv'
MACHINES = share_dir() / 'config' / 'validation' / 'bev_machine_types.csv'
HP_W = 745.699872
MPH_MPS = 0.44704
RPM = 2 * math.pi / 60
TOP_SPEED_MPH = 110.0          # maximum motor speed rule: N/V × this
BATTERY_KWH_PER_KG = 0.034     # battery size rule: 2022 BEVs carry 0.025-0.045 kWh/kg of ETW
CYCLES = ('udds', 'hwfet')
MIN_POWER_W_PER_KG = 30.0      # every other 2022 BEV of the list has 44-230 W/kg of ETW
POWER_W_PER_KG = 82.0          # power rule: the list's median of two-wheel drives
EXCLUDED = {  # (test vehicle ID, configuration) -> why the row is not a laboratory result
    ('1NFV5831', c): '129-132 / 109 MPGe are about 0.7 times the '
                     'laboratory results of the same drive unit in the heavier Bolt EUV '
                     '(173-184 / 148-150 MPGe, rows 1NY71250), i.e. label-adjusted values'
    for c in ('0', '1')}


@dataclasses.dataclass(frozen=True)
class BevConstants:
    """Global constants of the validation BEV (not per vehicle)."""

    drivetrain_efficiency: float = 0.97     # single reduction + differential
    rotating_fraction: float = 0.01486        # tuned
    wheel_radius_m: float = 0.34
    aux_power_w: float = 250.0              # 12 V loads and pumps, no climate control
    charger_efficiency: float = 0.9358      # level-2 on-board charger, AC → DC (tuned)
    charge_power_w: float = 7200.0
    charge_standby_power_w: float = 250.0   # the 12 V loads run on while the car charges (C2)
    regen_min_speed_mps: float = 1.4
    nominal_voltage_v: float = 400.0
    two_speed_efficiency: float = 0.8899      # gears = 2: shift clutches and a second mesh
    primary_share: float = 0.6              # all-wheel drives: primary machine's share (rule)


_MACHINE_TABLE = []


def machine_table(path=MACHINES):
    """Rows of the machine-type table (``config/validation/bev_machine_types.csv``)."""
    if path != MACHINES:
        return testlist.load_rows(path)
    if not _MACHINE_TABLE:
        _MACHINE_TABLE.extend(testlist.load_rows(path))
    return _MACHINE_TABLE


def machine_spec(row, table=None):
    """The machine-type table's entry for ``row``, or {} (unknown: the generic default).

    First entry whose make (empty = any) equals the row's, whose ``model_pattern`` (a
    regular expression) is found in the model name, and whose ``drive`` (empty = any; A
    stands for every all-wheel drive code) fits, all case-insensitive.
    """
    make, model = row['make'].upper(), row['model'].lower()
    awd = machines(row) > 1
    for e in machine_table() if table is None else table:
        if e['make'] and e['make'].upper() != make:
            continue
        if not re.search(e['model_pattern'], model):
            continue
        if e['drive'] and (e['drive'] == 'A') != awd:
            continue
        return e
    return {}


def load_rows(path=DATA):
    """Rows of the shipped BEV subset as dicts (strings)."""
    return testlist.load_rows(path)


def excluded_reason(row):
    """Why ``row`` is not comparable (:data:`EXCLUDED`), or '' when it is."""
    return EXCLUDED.get((row['test_vehicle_id'], row['configuration']), '')


def comparable(rows):
    """(rows kept, [(row, reason)] excluded by :data:`EXCLUDED`)."""
    kept = [r for r in rows if not excluded_reason(r)]
    return kept, [(r, excluded_reason(r)) for r in rows if excluded_reason(r)]


def split(rows):
    """(training, held-out): the comparable rows at even / odd positions of ``rows``.

    The position is the one in the shipped list, so excluding a row does not move others
    between the halves.
    """
    return ([r for r in rows[0::2] if not excluded_reason(r)],
            [r for r in rows[1::2] if not excluded_reason(r)])


def machine_label(row):
    """Group label of the machine types of ``row``: 'pm', 'pm + induction, sic', ..."""
    spec = machine_spec(row)
    if not spec:
        return 'not in the table (pm)'
    kinds = [spec['machine_type']]
    second = spec['secondary_machine_type']
    if machines(row) > 1 and second not in ('same', '', kinds[0]):
        kinds.append(second)
    label = ' + '.join(kinds)
    return label + (', sic' if spec['inverter'] == 'sic' else '')


def rated_power_w(row, mass_kg):
    """Traction power [W]: the list's rated hp, or the power rule when that is implausible.

    Returns (power, replaced): below :data:`MIN_POWER_W_PER_KG` of test mass (Hyundai Kona
    and Kia Niro Electric list 37-38 hp for their 150 kW drives) the rating is replaced by
    :data:`POWER_W_PER_KG` × mass.
    """
    p = number(row, 'rated_hp') * HP_W
    if p < MIN_POWER_W_PER_KG * mass_kg:
        return POWER_W_PER_KG * mass_kg, True
    return p, False


def machines(row):
    """Traction machines of a drive code: 2 for all-wheel drives (A, 4, P), else 1."""
    return 2 if row.get('drive', '') in ('A', '4', 'P') else 1


def gear_ratio(row, wheel_radius_m):
    """Motor-to-wheel reduction γ_m from N/V (rpm per mph), else the axle ratio, else 9."""
    nv = number(row, 'nv_ratio')
    if 20.0 < nv < 400.0:
        return nv * RPM / MPH_MPS * wheel_radius_m
    axle = number(row, 'axle_ratio')
    return axle if 4.0 <= axle <= 16.0 else 9.0


def vehicle_values(row, bc=BevConstants()):
    """Flat config values of one BEV from its test-list columns (module docstring)."""
    mass = number(row, 'etw_lb') * LB_KG
    r_w = bc.wheel_radius_m
    ratio = gear_ratio(row, r_w)
    w_max = ratio * TOP_SPEED_MPH * MPH_MPS / r_w
    spec = machine_spec(row)
    n = machines(row)
    eta = bc.two_speed_efficiency if number(row, 'gears') >= 2 else bc.drivetrain_efficiency
    return {
        'vehicle.name': f"{row['make']} {row['model']}",
        'vehicle.powertrain': 'bev',
        'vehicle.mass_kg': mass,
        'vehicle.rotating_mass_kg': bc.rotating_fraction * mass,
        'vehicle.wheel_radius_m': r_w,
        'vehicle.drivetrain_efficiency': eta,
        'road_load.model': 'epa',
        'road_load.epa_a_lbf': number(row, 'target_a_lbf'),
        'road_load.epa_b_lbf_per_mph': number(row, 'target_b_lbf_per_mph'),
        'road_load.epa_c_lbf_per_mph2': number(row, 'target_c_lbf_per_mph2'),
        'motor.model': 'generic',
        'motor.rated_power_w': rated_power_w(row, mass)[0],
        'motor.max_speed_radps': w_max,
        'motor.gear_ratio': ratio,
        'motor.machines': n,
        'motor.machines_turning': 1 if spec.get('secondary_disconnect') == 'Y' else n,
        'motor.machine_type': spec.get('machine_type') or 'pm',
        'motor.secondary_machine_type': spec.get('secondary_machine_type') or 'same',
        'motor.inverter': spec.get('inverter') or 'igbt',
        'motor.primary_share': bc.primary_share if n > 1 else 0.0,
        'motor.regen_min_speed_mps': bc.regen_min_speed_mps,
        'electrical.aux_power_w': bc.aux_power_w,
        'battery.model': 'circuit',
        'battery.chemistry': 'nmc',
        'battery.nominal_voltage_v': bc.nominal_voltage_v,
        'battery.energy_kwh': BATTERY_KWH_PER_KG * mass,
        'battery.soc_init': 0.8,
        'battery.soc_min': 0.0,
        'battery.soc_max': 1.0,
        'charger.efficiency': bc.charger_efficiency,
        'charger.power_w': bc.charge_power_w,
        'charger.standby_power_w': bc.charge_standby_power_w,
    }


SKIPPED = {}


def predict(row, bc=BevConstants()):
    """Predicted wall energy [kWh/100 mi] on UDDS and HWFET, and diagnostics, of one BEV."""
    cfg = validate_config(vehicle_values(row, bc))
    pt = build_powertrain(cfg)
    out = {}
    for name in CYCLES:
        t, v, slope = testlist.cycle(name)
        res = simulate(pt, t, v, slope)
        o = res.outputs
        dt = o['dt_s']
        e_b = float(np.sum(o['electric_power_w'] * dt))
        soc = 0.5 * (float(o['soc_start'][0]) + float(o['soc'][-1]))
        e_wall = wall_energy_j(e_b, float(pt.battery.ocv(soc)),
                               float(pt.battery.resistance(soc)), cfg['charger.efficiency'],
                               cfg['charger.power_w'], cfg['charger.standby_power_w'])
        miles = float(np.sum(o['speed_mps'] * dt)) / 1609.344
        out[name] = e_wall / 3.6e6 / miles * 100.0
        pm, wm = o['motor_power_w'], o['motor_torque_nm'] * o['motor_speed_radps']
        drive = (wm > 0) & (pm > 0)
        out[name + '_motor_eff'] = float(np.sum(wm[drive] * dt[drive])
                                         / np.sum(pm[drive] * dt[drive]))
    return out


def measured(row):
    """Measured wall energy [kWh/100 mi] on the charge-depleting UDDS and HWFET."""
    return {'udds': number(row, 'udds_kwh_per_100mi'),
            'hwfet': number(row, 'hwfet_kwh_per_100mi')}


def errors(rows, bc=BevConstants()):
    """Relative energy errors predicted/measured − 1 per vehicle: dict of arrays."""
    err = {k: [] for k in CYCLES}
    eff = {k: [] for k in CYCLES}
    keep = []
    for row in rows:
        try:
            p = predict(row, bc)
        except ConfigError as exc:
            SKIPPED[row['test_vehicle_id'] + row['configuration']] = str(exc)
            continue
        m = measured(row)
        for k in CYCLES:
            err[k].append(p[k] / m[k] - 1.0)
            eff[k].append(p[k + '_motor_eff'])
        keep.append(row)
    out = {k: np.array(v) for k, v in err.items()}
    out.update({k + '_motor_eff': np.array(v) for k, v in eff.items()})
    out['rows'] = keep
    return out


def score(rows, bc=BevConstants()):
    """Mean |error| over both cycles (the tuning objective); unrepresentable rows cost 50 %."""
    e = errors(rows, bc)
    a = np.abs(np.concatenate([e[k] for k in CYCLES]))
    return float((a.sum() + 0.5 * 2 * (len(rows) - len(e['rows']))) / (2 * len(rows)))


TUNED = {  # name -> (object, lo, hi)
    'no_load_fraction': ('motor', 0.002, 0.03),
    'no_load_power_exponent': ('motor', 0.1, 1.0),
    'copper_fraction': ('motor', 0.01, 0.3),
    'hysteresis_share': ('motor', 0.0, 1.0),
    'constant_share': ('motor', 0.0, 0.8),
    'charger_efficiency': ('vehicle', 0.85, 0.97),
    'rotating_fraction': ('vehicle', 0.0, 0.05),
    'mechanical_share': ('motor', 0.1, 0.6),
    'induction_magnetising_share': ('motor', 0.0, 3.0),
    'induction_copper_factor': ('motor', 1.0, 2.5),
    'eesm_excitation_share': ('motor', 0.0, 2.0),
    'eesm_copper_factor': ('motor', 1.0, 2.0),
    'sic_inverter_factor': ('motor', 0.3, 1.0),
    'two_speed_efficiency': ('vehicle', 0.85, 0.97),
}


def current_params():
    """Current values of the tuned constants."""
    src = {'motor': generic.MOTOR_CONSTANTS, 'vehicle': BevConstants()}
    return {k: getattr(src[o], k) for k, (o, _, _) in TUNED.items()}


def apply(params):
    """Set the motor constants of ``params``; returns the matching :class:`BevConstants`."""
    generic.MOTOR_CONSTANTS = dataclasses.replace(generic.MOTOR_CONSTANTS, **{
        k: v for k, v in params.items() if TUNED[k][0] == 'motor'})
    return BevConstants(**{k: v for k, v in params.items() if TUNED[k][0] == 'vehicle'})


SHAPE_SIZES = ((30e3, 120.0, 9000.0), (80e3, 254.0, 10390.0), (211e3, 420.0, 18000.0),
               (480e3, 900.0, 16000.0), (820e3, 1200.0, 20000.0), (1100e3, 1400.0, 20000.0))
PEAK_RANGE = (0.95, 0.98)   # published machine + inverter maps: 94-97 % peak, none above 98 %
CRUISE_MIN = 0.90           # and ≥ 90 % at highway cruise (20 kW at 0.4 ω_max)


def shape_violation(sizes=SHAPE_SIZES):
    """How far the generic PM machines (M1) of ``sizes`` leave the published shape.

    ``sizes``: (P_r [W], k_m7 [N·m], rpm). Shape: peak in :data:`PEAK_RANGE` (≥ 0.94 below
    80 kW), highway cruise ≥ :data:`CRUISE_MIN`. Returns the sum of the shortfalls (in
    efficiency), 0 when every size has the shape.
    """
    out = 0.0
    for p, t, rpm in sizes:
        d = generic.generic_motor(p, t, max_speed_radps=rpm * RPM)
        k = (d['motor.k_m0'], d['motor.k_m1'], d['motor.k_m2'], d['motor.k_m4'])
        w_max = rpm * RPM
        peak = float(np.nanmax(generic.motor_efficiency_grid(
            k, t, d['motor.base_speed_radps'], w_max, 121)[2]))
        lo = PEAK_RANGE[0] if p >= 80e3 else PEAK_RANGE[0] - 0.01
        out += max(0.0, lo - peak) + max(0.0, peak - PEAK_RANGE[1])
        wh = 0.4 * w_max
        t_h = 20e3 / wh
        eta = 20e3 / (20e3 + k[0] + k[1] * wh + k[2] * wh * wh + k[3] * t_h * t_h)
        out += max(0.0, CRUISE_MIN - eta)
    return out


def objective(rows, bc):
    """:func:`score` plus a penalty where a generic machine leaves the published shape.

    The list alone would buy a few tenths of a percent with machines no published map shows
    (a 1.1 MW drive peaking above 98 %, a 30 kW one below 94 %); :func:`shape_violation`
    keeps the tuned constants physical.
    """
    return score(rows, bc) + 10.0 * shape_violation()


def tune(rows, sweeps=2, log=print):
    """Bounded golden-section coordinate search of :data:`TUNED` minimising :func:`objective`."""
    params = current_params()
    log(f'start: {objective(rows, apply(params)):.4f}')
    params, best = coordinate_search(
        lambda p: objective(rows, apply(p)), params,
        {k: (lo, hi) for k, (_, lo, hi) in TUNED.items()},
        sweeps, 10, lambda sweep, name, x, b: log(f'sweep {sweep} {name} = {x:.6g}: {b:.4f}'))
    apply(params)
    return params, best


def main(argv=None):
    """Command line entry: validate (optionally tune first) and print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--tune', action='store_true')
    ap.add_argument('--limit', type=int, default=0)
    args = ap.parse_args(argv)
    listed = load_rows()[:args.limit or None]
    rows, excluded = comparable(listed)
    train, test = split(listed)
    bc = apply(current_params())
    if args.tune:
        params, _ = tune(train)
        print('tuned:', params)
        bc = apply(params)
    for title, sub in (('held-out (odd rows)', test), ('training (even rows)', train),
                       ('all', rows)):
        e = errors(sub, bc)
        both = np.concatenate([e[k] for k in CYCLES])
        print(f"{title}: n={len(e['rows'])}/{len(sub)} mean|e| {100 * np.abs(both).mean():.2f} %"
              f" udds mean {100 * e['udds'].mean():+.1f} % hwfet mean "
              f"{100 * e['hwfet'].mean():+.1f} %; median motor eff hwfet "
              f"{np.median(e['hwfet_motor_eff']):.3f} udds {np.median(e['udds_motor_eff']):.3f}")
    for row, why in excluded:
        print(f"excluded {row['test_vehicle_id']}/{row['configuration']}: {why}")
    if SKIPPED:
        print('not representable:', SKIPPED)
    return 0


if __name__ == '__main__':
    sys.exit(main())
