"""One model code on floats and arrays: the float namespace equals numpy, chains agree."""
import math

import numpy as np
import pytest

from energy_models import elementwise as ew
from energy_models.profile import one_interval, single_interval
from helpers import powertrain

VALUES = [-math.inf, -3.5, -1.0, -1e-300, 0.0, 1e-300, 0.5, 1.0, 2.0, 7.25, 1e12, math.inf]


def _same(got, want):
    want = np.asarray(want).item()
    assert type(got) in (float, int, bool), type(got)
    if isinstance(want, float) and math.isnan(want):
        assert math.isnan(got)
    else:
        assert got == want, (got, want)


def test_float_functions_equal_numpy():
    f = ew.FLOATS
    with np.errstate(all='ignore'):
        for a in VALUES:
            for fn in ('sqrt', 'log', 'cos', 'sin', 'isfinite', 'logical_not'):
                if fn in ('cos', 'sin') and math.isinf(a):
                    continue
                _same(getattr(f, fn)(a), getattr(np, fn)(a))
            _same(f.exp(min(a, 700.0)), np.exp(min(a, 700.0)))
            assert f.expm1(min(a, 700.0)) == pytest.approx(np.expm1(min(a, 700.0)), rel=1e-15)
            for b in VALUES:
                _same(f.minimum(a, b), np.minimum(a, b))
                _same(f.maximum(a, b), np.maximum(a, b))
                _same(f.where(a < b, a, b), np.where(a < b, a, b))
                if a <= b:
                    for x in VALUES:
                        _same(f.clip(x, a, b), np.clip(x, a, b))
    xs, ys = (0.0, 0.2, 0.5, 1.0), (300.0, 340.0, 360.0, 400.0)
    for x in (-1.0, 0.0, 0.1, 0.2, 0.35, 0.5, 0.99, 1.0, 2.0):
        assert f.searchsorted(xs, x) == np.searchsorted(xs, x, side='right')
        assert f.interp(x, xs, ys) == pytest.approx(np.interp(x, xs, ys), rel=1e-15)
    assert f.interp(0.3, (0.0,), (350.0,)) == 350.0
    assert ew.ops(1.0) is f and ew.ops(1.0, 2) is f
    assert ew.ops(np.zeros(1)) is np and ew.ops(1.0, np.zeros(3)) is np


def _intervals(rng, n):
    for k in range(n):
        v0, v1 = rng.choice([0.0, 0.0, 0.5, 3.0, 12.0, 25.0, 38.0], 2) * rng.uniform(0.8, 1.2)
        if k % 5 == 0:
            v0 = v1 = 0.0
        dt = float(rng.choice([0.01, 0.1, 1.0, 2.0]))
        yield float(v0), float(v1), dt, float(rng.uniform(-0.08, 0.08))


MEASURED = {
    'icev_compact': ('engine_torque_nm', 'engine_speed_radps', 'fuel_power_w'),
    'bev_compact': ('motor_torque_nm', 'motor_speed_radps', 'battery_power_w'),
    'ebike': ('cyclist_power_w', 'cadence_radps', 'battery_power_w'),
    'bicycle': ('cyclist_power_w', 'cadence_radps'),
    'hev_parallel': ('engine_torque_nm', 'engine_speed_radps', 'fuel_power_w',
                     'motor_torque_nm', 'motor_speed_radps', 'battery_power_w'),
    'hev_series': ('engine_torque_nm', 'engine_speed_radps', 'fuel_power_w',
                   'motor_torque_nm', 'motor_speed_radps', 'battery_power_w'),
    'hev_parallel hybrid.motor_through_gearbox=false battery.soc_init=0.12': (
        'battery_power_w',),
    'ebike ebike.mode=on_demand': ('cyclist_power_w', 'cadence_radps', 'battery_power_w'),
    'ebike ebike.mode=on_demand ebike.ems_objective=fatigue cyclist.recovery_model=constant '
    'cyclist.fatigue_basis=power battery.soc_init=0.12': ('cyclist_power_w',),
}
BRANCHES = {'bicycle': 2}


@pytest.mark.parametrize('config', list(MEASURED))
def test_chain_on_floats_equals_chain_on_arrays(config):
    """Every output of run() on an interval of floats = run() on one-element arrays."""
    pt = powertrain(*config.split())
    rng = np.random.default_rng(3)
    state = pt.initial_state()
    scale = {'engine_torque_nm': 150.0, 'engine_speed_radps': 300.0, 'fuel_power_w': 4e4,
             'motor_torque_nm': 200.0, 'motor_speed_radps': 500.0, 'battery_power_w': 3e4,
             'cyclist_power_w': 250.0, 'cadence_radps': 9.0}
    seen_modes = set()
    slow = 0.3 if 'bi' in config else 1.0
    for k, (v0, v1, dt, slope) in enumerate(_intervals(rng, 200)):
        v0, v1 = v0 * slow, v1 * slow
        meas = {}
        if k % 3 == 0:
            for name in MEASURED[config]:
                meas[name] = float(rng.normal(0.3, 0.6) * scale[name]) \
                    if rng.random() < 0.7 else math.nan
        a = single_interval(0.0, v0, slope, dt, v1, slope, measured=meas)
        f = one_interval(0.0, v0, slope, dt, v1, slope, meas)
        out_a, st_a = pt.run(a, state)
        out_f, st_f = pt.run(f, state)
        assert set(out_a) == set(out_f)
        for key, arr in out_a.items():
            want, got = arr.item(), out_f[key]
            assert type(got) is type(want), (key, type(got), type(want))
            assert got == pytest.approx(want, rel=1e-13, abs=1e-9, nan_ok=True), key
        for key, x in st_a.to_dict().items():
            assert st_f.to_dict()[key] == pytest.approx(x, rel=1e-13, abs=1e-12, nan_ok=True), key
        seen_modes.add(tuple(out_f.get(key) for key in (
            'engine_mode', 'engine_source', 'motor_source', 'cyclist_source', 'rider_share',
            'motor_torque_clipped', 'battery_clipped', 'hybrid_mode')))
        state = st_f if k % 7 else pt.initial_state()
    assert len(seen_modes) >= BRANCHES.get(config, 4)    # several branches were taken
