"""Battery equivalent circuit (2.39), efficiency models (2.40), limits and SoC (2.41)."""
import numpy as np
import pytest

from energy_models.battery import Battery, battery_current, terminal_power

B = Battery('circuit', 3600.0 * 50, (), (360.0,), (), (0.1,))


def test_current_solves_the_circuit():
    p = np.array([-60e3, -1.0, 0.0, 1e-3, 20e3, 300e3])
    i = battery_current(p, 360.0, 0.1)
    # V_b0 I - R I² = P_l exactly, and the root is the physical (small-current) one
    np.testing.assert_allclose(360 * i - 0.1 * i * i, p, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(i, (360 - np.sqrt(360 ** 2 - 4 * 0.1 * p)) / (2 * 0.1),
                               rtol=1e-9, atol=1e-12)
    assert battery_current(1000.0, 360.0, 0.0) == pytest.approx(1000 / 360)


def test_p_b_formula_2_39():
    p_l = 30e3
    op = B.operate(np.array([p_l]), np.array([0.5]))
    v0, r = 360.0, 0.1
    p_b = v0 ** 2 / (2 * r) - v0 * np.sqrt((v0 ** 2 - 4 * p_l * r) / (4 * r ** 2))
    assert op['electric_power_w'][0] == pytest.approx(p_b, rel=1e-10)
    assert op['electric_power_w'][0] - op['terminal_power_w'][0] == pytest.approx(
        r * op['current_a'][0] ** 2)                   # losses R I²
    assert op['voltage_v'][0] == pytest.approx(v0 - r * op['current_a'][0])


def test_demand_beyond_max_power_transfer_is_clipped_not_nan():
    p_max = 360.0 ** 2 / (4 * 0.1)
    op = B.operate(np.array([2 * p_max, p_max, -1e7]), np.zeros(3) + 0.5)
    assert np.all(np.isfinite(op['current_a']))
    assert op['terminal_power_w'][0] == pytest.approx(p_max)
    assert op['battery_clipped'][0] and op['battery_deficit_w'][0] == pytest.approx(p_max)
    assert op['current_a'][0] == pytest.approx(360 / 0.2)


def test_power_current_voltage_limits():
    b = Battery('circuit', 3600.0 * 50, (), (360.0,), (), (0.1,), max_discharge_power_w=50e3,
                max_charge_power_w=20e3, max_discharge_current_a=120.0,
                max_charge_current_a=200.0, min_voltage_v=350.0, max_voltage_v=365.0)
    op = b.operate(np.array([80e3, -80e3, 10e3]), np.full(3, 0.5))
    i = op['current_a']
    v = op['voltage_v']
    # binding: voltage ≥ 350 V → I ≤ 100 A (tighter than 120 A and 50 kW); charge V ≤ 365 → I ≥ -50
    assert i[0] == pytest.approx(100.0) and v[0] == pytest.approx(350.0)
    assert i[1] == pytest.approx(-50.0) and v[1] == pytest.approx(365.0)
    assert op['battery_clipped'].tolist() == [True, True, False]
    assert terminal_power(i[2], 360.0, 0.1) == pytest.approx(10e3)


def test_efficiency_and_lossless_models():
    b = Battery('efficiency', 3600.0, (), (100.0,), (), (0.0,), efficiency=0.9)
    op = b.operate(np.array([900.0, -900.0]), np.full(2, 0.5))
    np.testing.assert_allclose(op['electric_power_w'], [1000.0, -810.0])       # (2.40)
    b0 = Battery('lossless', 3600.0, (), (100.0,), (), (0.0,))
    np.testing.assert_allclose(b0.operate(np.array([900.0]), np.array([0.5]))['electric_power_w'],
                               [900.0])


def test_soc_coulomb_counting_by_hand():
    # 36 A for 100 s from a 10 Ah battery: ΔSoC = 3600 C / 36000 C = 0.1
    b = Battery('lossless', 3600.0 * 10, (), (100.0,), (), (0.0,))
    op, soc = b.simulate(np.full(100, 3600.0), np.ones(100), 0.8)
    assert soc == pytest.approx(0.7)
    np.testing.assert_allclose(op['soc'], 0.8 - 0.001 * np.arange(1, 101))
    assert op['soc_start'][0] == 0.8


def test_soc_dependent_tables_fixed_point_equals_sequential_recursion():
    b = Battery('circuit', 3600.0 * 20, (0.0, 0.5, 1.0), (300.0, 350.0, 400.0), (0.0, 1.0),
                (0.2, 0.1), soc_min=0.1, soc_max=0.95)
    rng = np.random.default_rng(1)
    p = rng.normal(10e3, 15e3, 5000)
    dt = rng.uniform(0.5, 1.5, 5000)
    op, soc_last = b.simulate(p, dt, 0.9, chunk=700)
    soc = 0.9
    ref = []
    for k in range(len(p)):
        i = b.operate(p[k:k + 1], np.array([soc]))['current_a'][0]
        soc -= i * dt[k] / b.capacity_c
        ref.append(soc)
    np.testing.assert_allclose(op['soc'], ref, rtol=0, atol=1e-13)
    assert soc_last == pytest.approx(ref[-1], abs=1e-13)
    assert op['soc_out_of_window'].any() == (min(ref) < 0.1)


def test_ocv_and_resistance_tables():
    b = Battery('circuit', 1.0, (0.0, 1.0), (300.0, 400.0), (0.0, 1.0), (0.2, 0.1))
    assert b.ocv(0.25) == pytest.approx(325.0)
    assert b.resistance(0.5) == pytest.approx(0.15)
    assert b.ocv(1.5) == pytest.approx(400.0)          # clamped outside the table
    assert Battery('efficiency', 1.0, (), (300.0,), (), (0.2,)).resistance(0.5) == 0.0


@pytest.mark.parametrize('override, msg', [
    ('battery.soc_init=1.5', r'battery.soc_init = 1.5 out of range: allowed \[0, 1\]'),
    ('battery.ocv_soc=[0, 0.5]', 'breakpoints'),
    ('battery.soc_min=0.96', 'must be below battery.soc_max'),
    ('battery.resistance_soc=[0, 0, 0.5, 1]', 'increase strictly'),
    ('battery.max_charge_power_w=-5', 'out of range'),
    ('battery.model=lead', 'allowed {circuit, efficiency, lossless}'),
])
def test_battery_config_rules(override, msg):
    from energy_models.params import ConfigError
    from nodes.common.config import load_config
    with pytest.raises(ConfigError, match=msg):
        load_config('bev_compact', [override])


@pytest.mark.parametrize('model', ['circuit', 'efficiency', 'lossless'])
def test_battery_models_in_the_chain_order_losses(model):
    from energy_models import simulate
    from helpers import cycle, powertrain
    t, v, s = cycle('udds')
    res = simulate(powertrain('bev_compact', f'battery.model={model}'), t, v, s)
    tot = res.summary
    loss = tot['battery_energy_j'] - tot['battery_terminal_energy_j']
    if model == 'lossless':
        assert loss == pytest.approx(0.0, abs=1e-6)
    else:
        assert loss > 0        # losses in both discharge and charge
    # SoC change equals the charge drawn: ΔSoC = -∫ I dt / Q
    q = res.outputs['current_a'] * res.outputs['dt_s']
    assert tot['soc_initial'] - tot['soc_final'] == pytest.approx(q.sum() / (3600 * 66.2))


@pytest.mark.parametrize('model', ['circuit', 'efficiency', 'lossless'])
def test_scalar_view_equals_vectorised_model(model):
    from energy_models.battery import ScalarBattery
    b = Battery(model, 3600.0 * 40, (0.0, 0.5, 1.0), (300.0, 350.0, 400.0), (0.0, 1.0),
                (0.2, 0.1), efficiency=0.93)
    sb = ScalarBattery(b)
    for soc in (-0.1, 0.0, 0.3, 0.5, 0.77, 1.0, 1.2):
        for p in (-40e3, -1.0, 0.0, 2.5e3, 60e3):
            op = b.operate(np.array([p]), np.array([soc]))
            assert sb.current(p, soc) == pytest.approx(op['current_a'][0], rel=1e-12, abs=1e-12)
            i = op['current_a'][0]
            assert sb.terminal_power(i, soc) == pytest.approx(p, rel=1e-9, abs=1e-6)


@pytest.mark.parametrize('model', ['circuit', 'efficiency', 'lossless'])
def test_array_operate_is_the_float_operate_on_each_interval(model):
    """Battery.operate on arrays (a compiled loop) = the float path, exactly, limits included."""
    b = Battery(model, 3600.0 * 50, (0.0, 0.5, 1.0), (330.0, 360.0, 390.0), (0.0, 1.0),
                (0.12, 0.08), 0.93, 0.1, 0.95, 40e3, 30e3, 150.0, 120.0, 300.0, 400.0)
    rng = np.random.default_rng(3)
    p, soc = rng.normal(0.0, 5e4, 300), rng.uniform(0.0, 1.0, 300)
    arr = b.operate(p, soc)
    for k in range(0, 300, 7):
        one = b.operate(float(p[k]), float(soc[k]))
        for key, x in one.items():
            assert arr[key][k] == x, key
    # independent checks: P_b = V_b0 I_b; circuit P_l = V_b I_b with V_b = V_b0 - R_b I_b,
    # efficiency P_b = P_l / η discharging, P_l η charging
    p_l, p_b = arr['terminal_power_w'], arr['electric_power_w']
    np.testing.assert_allclose(arr['ocv_v'] * arr['current_a'], p_b, rtol=1e-12)
    if model == 'efficiency':
        np.testing.assert_allclose(p_b, np.where(p_l >= 0, p_l / 0.93, p_l * 0.93), rtol=1e-12)
    elif model == 'lossless':
        np.testing.assert_array_equal(p_b, p_l)
    if model == 'circuit':
        np.testing.assert_allclose(arr['voltage_v'] * arr['current_a'], p_l, rtol=1e-9,
                                   atol=1e-6)
        v = arr['voltage_v'][arr['current_a'] > 0]
        assert v.min() >= 300.0 - 1e-9                  # the minimum terminal voltage holds
    assert arr['current_a'].max() <= 150.0 + 1e-9 and arr['current_a'].min() >= -120.0 - 1e-9
    assert arr['terminal_power_w'].max() <= 40e3 + 1e-6
    assert arr['terminal_power_w'].min() >= -30e3 - 1e-6
    assert arr['battery_clipped'].any() and not arr['battery_clipped'].all()


def test_array_operate_without_numba_equals_compiled(monkeypatch):
    """The battery loop's Python source on lists = its compiled code."""
    from energy_models import battery_kernel as bk
    b = Battery('circuit', 3600.0 * 50, (0.0, 1.0), (330.0, 390.0), (), (0.1,), 0.95, 0.1, 0.95,
                40e3, 30e3, 0.0, 0.0, 300.0, 0.0)
    p, soc = np.linspace(-6e4, 6e4, 101), np.linspace(0.05, 0.95, 101)
    a = b.operate(p, soc)
    monkeypatch.setattr(bk, '_COMPILED', {'operate_rows': None})
    c = b.operate(p, soc)
    for key in a:
        np.testing.assert_array_equal(a[key], c[key])
