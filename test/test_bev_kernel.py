"""The BEV online interval as one kernel call (energy_models.bev_kernel).

The fused step (compiled, and the same function in Python) against the element-wise chain
it replaces (``powertrain.fused = False``), bit for bit, over the bundled cycles with the
motor and battery limits active.
"""
import json
import math
import os

import numpy as np
import pytest

from energy_models import bev_kernel as bk, OnlineEstimator, simulate
from helpers import cycle, powertrain, run_without_numba

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# (config, overrides, cycle, what the run must contain)
CASES = {
    'compact_udds': ('bev_compact', (), 'udds', ('regen',)),
    'compact_us06': ('bev_compact', (), 'us06', ('regen', 'torque_limit')),
    'compact_hwfet': ('bev_compact', (), 'hwfet', ('regen',)),
    'spec_udds': ('generic_bev_spec', (), 'udds', ('regen',)),
    'spec_us06': ('generic_bev_spec', (), 'us06', ('regen', 'torque_limit')),
    'spec_hwfet': ('generic_bev_spec', (), 'hwfet', ('regen',)),
    'battery_limits': ('bev_compact', ('battery.capacity_ah=2', 'battery.soc_init=0.12',
                                       'battery.max_discharge_current_a=60',
                                       'motor.regen_min_speed_mps=3'),
                       'us06', ('battery_clipped', 'soc_out_of_window', 'regen_cut')),
}


def _steps(pt, t, v, s):
    est = OnlineEstimator(pt)
    rows = [est.step(t[k], v[k], s[k]).outputs for k in range(len(t))]
    return [r for r in rows if r is not None], est


def _numba_or_skip():
    if not bk.warm_up():
        pytest.skip('Numba not available')


def _check_contains(case, rows, pt):
    *_, wanted = CASES[case]
    for what in wanted:
        if what == 'regen':
            assert any(r['motor_power_w'] < 0 and r['current_a'] < 0 for r in rows)
        elif what == 'torque_limit':
            assert any(r['motor_torque_clipped'] and r['motor_power_deficit_w'] > 0
                       for r in rows)
        elif what == 'regen_cut':      # braking below the regen speed: all to the brakes
            slow = [r for r in rows if 0 < r['speed_mps'] < pt.regen_min_speed_mps
                    and r['wheel_force_n'] < 0]
            assert slow and all(r['motor_torque_nm'] == 0.0 for r in slow)
        else:
            assert any(r[what] for r in rows), what
    assert any(r['speed_mps'] == 0.0 and r['motor_power_w'] == 0.0 for r in rows)


@pytest.mark.parametrize('case', sorted(CASES))
@pytest.mark.parametrize('python', [False, True])
def test_fused_step_equals_the_element_wise_chain(case, python, monkeypatch):
    """Every interval, output order and type, state and totals bit for bit as the chain."""
    if not python:
        _numba_or_skip()
    config, extra, name, _ = CASES[case]
    t, v, s = cycle(name)
    chain = powertrain(config, *extra)
    chain.fused = False
    a, ea = _steps(chain, t, v, s)
    if python:
        monkeypatch.setattr(bk, '_COMPILED', dict.fromkeys(bk.KERNELS))
    fused = powertrain(config, *extra)
    calls = []
    real = fused._run_step
    fused._run_step = lambda *x: calls.append(x[1]) or real(*x)
    b, eb = _steps(fused, t, v, s)
    assert len(calls) == len(b) and set(calls) == {not python}
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert [(k, type(val)) for k, val in x.items()] == [(k, type(val)) for k, val in y.items()]
        assert x == y
    assert json.dumps(ea.state.to_dict()) == json.dumps(eb.state.to_dict())
    assert ea.summary() == eb.summary()
    _check_contains(case, a, chain)


def test_step_equals_the_batch():
    """The fused steps = the element-wise batch (chunked SoC recursion) to round-off."""
    t, v, s = cycle('us06')
    pt = powertrain('bev_compact')
    rows, est = _steps(pt, t, v, s)
    batch = simulate(pt, t, v, s)
    assert list(batch.outputs) == list(rows[0])
    for key, arr in batch.outputs.items():
        np.testing.assert_allclose(np.array([r[key] for r in rows], dtype=float),
                                   arr.astype(float), rtol=1e-12, atol=1e-9, err_msg=key)
    assert est.state.powertrain.soc == pytest.approx(batch.state.soc, rel=1e-12)


def test_measured_inputs_and_the_batch_take_the_element_wise_chain():
    """Measured battery power or motor torque, arrays, a wind profile: not the kernel."""
    from energy_models.profile import intervals, one_interval
    pt = powertrain('bev_compact')
    state = pt.initial_state()
    plain = one_interval(0.0, 10.0, 0.0, 1.0, 11.0, 0.0)
    assert pt._fused(plain, state) is not None
    iv = one_interval(0.0, 10.0, 0.0, 1.0, 11.0, 0.0, {'battery_power_w': 5000.0})
    assert pt._fused(iv, state) is None
    out, _ = pt.run(iv, state)
    assert out['terminal_power_w'] == 5000.0 and out['motor_source'] == 2
    assert pt._fused(intervals(np.arange(5.0), np.full(5, 10.0)), state) is None
    wind = intervals(np.arange(5.0), np.full(5, 10.0), wind_mps=np.full(5, 2.0))
    assert pt._fused(wind, state) is None


def test_hand_calculation_of_one_interval():
    """One traction interval by hand: wheel force, (2.31)/(2.32), (2.36), (2.38), (2.41)."""
    pt = powertrain('bev_compact')
    from energy_models.profile import one_interval
    iv = one_interval(0.0, 10.0, 0.0, 1.0, 11.0, 0.0)
    assert pt._fused(iv, pt.initial_state()) is not None
    out, new = pt.run(iv, pt.initial_state())
    v, a = 10.5, 1.0
    road = pt.road
    f_w = road.inertial_mass_kg * a + road.c0_n + road.c1_nspm * v + road.c2_ns2pm2 * v * v
    assert out['wheel_force_n'] == pytest.approx(f_w, rel=1e-12)
    w = pt.ratio * v / pt.wheel_radius_m
    t = f_w * pt.wheel_radius_m / (pt.ratio * pt.efficiency)
    assert out['motor_speed_radps'] == pytest.approx(w, rel=1e-12)
    assert out['motor_torque_nm'] == pytest.approx(t, rel=1e-12)
    k = pt.motor.k
    p_m = (k[4] + k[5] * w + k[6] * w * w) * t * t + k[3] * w * t + k[2] * w * w + k[1] * w + k[0]
    assert out['motor_power_w'] == pytest.approx(p_m, rel=1e-12)
    p_l = p_m + pt.aux_power_w
    assert out['terminal_power_w'] == pytest.approx(p_l, rel=1e-12)
    assert out['electric_power_w'] == pytest.approx(out['ocv_v'] * out['current_a'], rel=1e-12)
    assert out['current_a'] * out['voltage_v'] == pytest.approx(p_l, rel=1e-9)   # (2.39)
    soc0 = pt.initial_state().soc
    assert new.soc == pytest.approx(soc0 - out['current_a'] / pt.battery.capacity_c, rel=1e-15)
    assert math.isfinite(new.soc)


def test_switched_off_by_the_environment():
    """VEHICLE_ENERGY_NUMBA=0: no compiled kernel, the fused step runs as Python, same numbers."""
    code = (
        'from energy_models import bev_kernel as bk, jit, OnlineEstimator\n'
        'from helpers import cycle, powertrain\n'
        'assert jit.numba_module() is None and bk.compiled("bev_step") is None\n'
        'import sys; assert "numba" not in sys.modules\n'
        't, v, s = cycle("us06")\n'
        'rows = []\n'
        'for fused in (True, False):\n'
        '    pt = powertrain("bev_compact"); pt.fused = fused\n'
        '    est = OnlineEstimator(pt)\n'
        '    rows.append([est.step(t[k], v[k], s[k]).outputs for k in range(400)])\n'
        'assert rows[0] == rows[1]\n'
        'print("ok")\n')
    run_without_numba(code)


def test_replaced_attributes_reach_the_kernel():
    """Auxiliary load and regenerative share replaced after the first steps: the chain's."""
    t, v, s = cycle('udds')
    pt = powertrain('bev_compact')
    _steps(pt, t[:100], v[:100], s[:100])
    pt.aux_power_w, pt.regen_fraction = 2500.0, 0.5
    fused, _ = _steps(pt, t, v, s)
    pt.fused = False
    chain, _ = _steps(pt, t, v, s)
    assert fused == chain
    assert all(r['terminal_power_w'] == r['motor_power_w'] + 2500.0 for r in fused
               if not r['battery_clipped'])
