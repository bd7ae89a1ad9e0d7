"""Machine types, inverters and multi-machine drives of the generic motor (M2), (2.36b).

Each shape is checked against a hand calculation from the documented constants: the
no-load loss of one machine at base speed is P_nl = f_nl · 100 kW · (P_1/100 kW)^β (M1),
an induction machine adds its magnetising loss, an unexcited machine drags its iron loss
(permanent magnet) or its mechanical loss only (induction, EESM), a disconnected one nothing.
"""
import math

import numpy as np
import pytest

from energy_models import generic, validate_config
from energy_models.elementwise import FLOATS
from energy_models.motor import QuadraticMotor
from energy_models.params import ConfigError

RPM = 2 * math.pi / 60
C = generic.MOTOR_CONSTANTS


def _p_nl(p_one):
    return C.no_load_fraction * 100e3 * (p_one / 100e3) ** C.no_load_power_exponent


def _cfg(**extra):
    values = {'vehicle.powertrain': 'bev', 'motor.model': 'generic',
              'motor.rated_power_w': 150e3, 'motor.k_m7': 310.0,
              'motor.max_speed_radps': 16000 * RPM, 'motor.gear_ratio': 9.0,
              'battery.capacity_ah': 200.0, 'battery.ocv_v': [400.0]}
    values.update({f'motor.{k}': v for k, v in extra.items()})
    return validate_config(values)


def _motor(**extra):
    return QuadraticMotor.from_config(_cfg(**extra))


def test_no_load_loss_of_each_machine_type_by_hand():
    wb = 150e3 / 310.0
    p_nl = _p_nl(150e3)
    pm, im, ee = (_motor(machine_type=k) for k in ('pm', 'induction', 'eesm'))
    assert pm.electric_power(0.0, wb) == pytest.approx(p_nl, rel=1e-12)
    assert im.electric_power(0.0, wb) == pytest.approx(
        p_nl * (1 + C.induction_magnetising_share), rel=1e-12)
    assert ee.electric_power(0.0, wb) == pytest.approx(
        p_nl * (1 + C.eesm_excitation_share), rel=1e-12)
    # copper: k_m4 = c_cu P_r / k_m7² (PM), times the type's factor
    k4 = C.copper_fraction * 150e3 / 310.0 ** 2
    assert pm.k[4] == pytest.approx(k4, rel=1e-12)
    assert im.k[4] == pytest.approx(k4 * C.induction_copper_factor, rel=1e-12)
    assert ee.k[4] == pytest.approx(k4 * C.eesm_copper_factor, rel=1e-12)
    # a SiC inverter lowers the inverter's share of the constant and copper terms
    sic = _motor(inverter='sic')
    f = 1 - C.inverter_loss_share * (1 - C.sic_inverter_factor)
    assert sic.k[0] == pytest.approx(pm.k[0] * f, rel=1e-12) and sic.k[0] < pm.k[0]
    assert sic.k[4] == pytest.approx(pm.k[4] * f, rel=1e-12)
    assert sic.k[1:3] == pm.k[1:3]


def test_induction_part_load_efficiency_below_pm_and_peak_in_published_range():
    w_max = 16000 * RPM
    pm, im, ee = (_motor(machine_type=k) for k in ('pm', 'induction', 'eesm'))
    wh = 0.4 * w_max                         # highway cruise: 20 kW at 0.4 ω_max
    assert im.efficiency(20e3 / wh, wh) < pm.efficiency(20e3 / wh, wh)
    assert pm.efficiency(20e3 / wh, wh) >= 0.90
    wc = 0.15 * w_max                        # city: 5 kW at 0.15 ω_max
    gap_city = pm.efficiency(5e3 / wc, wc) - im.efficiency(5e3 / wc, wc)
    assert gap_city > pm.efficiency(20e3 / wh, wh) - im.efficiency(20e3 / wh, wh) > 0
    for m in (pm, ee):
        w, t = np.meshgrid(np.linspace(0.02, 1.0, 150) * w_max,
                           np.linspace(0.005, 1.0, 150) * m.peak_torque_nm)
        eta = np.where(t <= m.max_torque(w), m.efficiency(t, w), np.nan)
        assert 0.95 <= np.nanmax(eta) <= 0.975


@pytest.mark.parametrize('second,turning,drag_factor', [
    ('pm', 2, 1.0), ('induction', 2, None), ('eesm', 2, None), ('pm', 1, 0.0),
    ('induction', 1, 0.0)])
def test_two_machine_drive_partial_mode_by_hand(second, turning, drag_factor):
    """Primary alone at light load; the other machine drags (PM), less (unexcited), or not."""
    share = 0.6
    m = _motor(machines=2, machines_turning=turning, secondary_machine_type=second,
               primary_share=share)
    wb = 150e3 / 310.0
    p1, p2 = share * 150e3, (1 - share) * 150e3
    iron2 = (1 - C.constant_share) * _p_nl(p2)          # speed-dependent no-load at ω_b
    if drag_factor is None:
        drag_factor = C.mechanical_share                # bearings, seals, windage only
    assert m.partial_torque_fraction == share
    k4_1 = C.copper_fraction * p1 / (share * 310.0) ** 2
    t = 2.0                                             # light load: partial is cheaper
    expected = t * wb + _p_nl(p1) + drag_factor * iron2 + k4_1 * t * t
    assert m.electric_power(t, wb) == pytest.approx(expected, rel=1e-9)
    drag = m.electric_power(0.0, wb) - _p_nl(p1)
    assert drag == pytest.approx(drag_factor * iron2, rel=1e-9)
    # beyond the primary's torque only the all-machines mode (every machine excited)
    t_big = 0.9 * 310.0
    mag = {'pm': 0.0, 'induction': C.induction_magnetising_share,
           'eesm': C.eesm_excitation_share}[second]
    cu = {'pm': 1.0, 'induction': C.induction_copper_factor, 'eesm': C.eesm_copper_factor}
    k4_2 = cu[second] * C.copper_fraction * p2 / ((1 - share) * 310.0) ** 2
    full = (t_big * wb + _p_nl(p1) + _p_nl(p2) * (1 + mag)
            + t_big ** 2 / (1 / k4_1 + 1 / k4_2))
    assert m.electric_power(t_big, wb) == pytest.approx(full, rel=1e-9)
    # (2.36b) is the cheaper mode; the float path gives the array path's numbers
    tt = np.linspace(-300.0, 300.0, 61)
    p = m.electric_power(tt, np.full_like(tt, wb))
    one = QuadraticMotor(m.k, m.peak_torque_nm, m.base_speed_radps, m.max_speed_radps)
    assert np.all(p <= one.electric_power(tt, wb) + 1e-9)
    assert [m.electric_power(float(x), float(wb)) for x in tt] == pytest.approx(list(p))
    assert FLOATS.minimum(1.0, 2.0) == 1.0


def test_machine_type_config_errors():
    with pytest.raises(ConfigError, match='machine_type'):
        _cfg(machine_type='switched_reluctance')
    with pytest.raises(ConfigError, match='inverter'):
        _cfg(inverter='gan')
    values = {'vehicle.powertrain': 'bev', 'motor.k_m7': 300.0, 'motor.base_speed_radps': 500.0,
              'motor.gear_ratio': 9.0, 'motor.partial_k': [1.0, 2.0],
              'battery.capacity_ah': 200.0, 'battery.ocv_v': [400.0]}
    with pytest.raises(ConfigError, match='partial_k has 2 values'):
        QuadraticMotor.from_config(validate_config(values))


@pytest.mark.parametrize('kind', ['pm', 'induction', 'eesm'])
@pytest.mark.parametrize('power_kw,torque_nm,max_rpm', [
    (30.0, 120.0, 9000.0), (211.0, 420.0, 18000.0), (1100.0, 1400.0, 20000.0)])
def test_every_machine_type_representable_30_kw_to_1_1_mw(kind, power_kw, torque_nm, max_rpm):
    for machines in (1, 2, 4):
        cfg = validate_config({'vehicle.powertrain': 'bev', 'motor.model': 'generic',
                               'motor.rated_power_w': power_kw * 1e3, 'motor.k_m7': torque_nm,
                               'motor.max_speed_radps': max_rpm * RPM, 'motor.gear_ratio': 9.0,
                               'motor.machines': machines, 'motor.machine_type': kind,
                               'battery.capacity_ah': 200.0, 'battery.ocv_v': [400.0]})
        m = QuadraticMotor.from_config(cfg)
        wh = 0.4 * max_rpm * RPM
        eta = m.efficiency(20e3 / wh, wh)     # 2 % of 1.1 MW: induction 0.83 (magnetising)
        assert (0.88 if kind == 'pm' else 0.80) < eta < 0.98
        assert (len(m.partial_k) == 7) == (machines > 1)


def test_partial_mode_is_for_the_bev_chain_only():
    from energy_models.motor import check_motor
    values = {'vehicle.powertrain': 'hev_parallel', 'motor.partial_k': [0.0] * 7,
              'motor.base_speed_radps': 300.0, 'motor.max_speed_radps': 1000.0}
    with pytest.raises(ConfigError, match='bev only, not hev_parallel'):
        check_motor(values)
    check_motor(dict(values, **{'vehicle.powertrain': 'bev'}))
    derived = generic.derived_values({'vehicle.powertrain': 'hev_parallel',
                                      'motor.model': 'generic', 'motor.rated_power_w': 60e3,
                                      'motor.k_m7': 200.0, 'motor.max_speed_radps': 1200.0,
                                      'motor.machines': 2})
    assert derived['motor.partial_k'] == [] and derived['motor.k_m0'] > 0
