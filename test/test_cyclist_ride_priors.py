"""``fit ride`` robustness: plausible CdA/C_rr ranges (soft bounds) and the Huber loss.

Rides are synthesised here from an explicit energy balance with known CdA, C_rr, mass and
drivetrain efficiency; the fit is scored on a part it was not fitted on.
"""
import numpy as np
import pytest

from energy_models.cycling_fit import crank_power, fit_power, huber_residual, outside, \
    power_rmse
from nodes.rides.calibrate import plausible_range

TRUE = (0.30, 0.005, 80.0, 0.975)       # CdA [m²], C_rr, total mass [kg], η
START = np.array([0.32, 0.005, 80.0, 0.976])


def ride(n, v0, dv, offset_w=None, seed=0):
    """1 Hz samples (t, v, a, slope, meter power) of TRUE at v0 ± dv on rolling grades."""
    rng = np.random.default_rng(seed)
    t = np.arange(float(n))
    v = v0 + dv * np.sin(t / 67.0) + 0.2 * np.sin(t / 13.0)
    slope = np.arctan(0.02 * np.sin(t / 151.0) + 0.01 * np.sin(t / 41.0))
    a = np.gradient(v, t)
    p = crank_power(TRUE, v, a, slope) + rng.normal(0.0, 5.0, n)
    if offset_w is not None:
        p = p + offset_w(v)
    return t, v, a, slope, np.maximum(p, 0.0)


def test_outside_is_zero_inside_and_linear_beyond():
    assert outside(0.30, 0.22, 0.45, 0.05) == 0.0
    assert outside(0.12, 0.22, 0.45, 0.05) == pytest.approx(-2.0)
    assert outside(0.55, 0.22, 0.45, 0.05) == pytest.approx(2.0)


def test_huber_residual_squares_to_twice_the_huber_loss():
    r = np.array([-100.0, -10.0, 0.0, 5.0, 40.0])
    c = 20.0
    loss = np.where(np.abs(r) <= c, 0.5 * r ** 2, c * (np.abs(r) - 0.5 * c))
    assert huber_residual(r, c) ** 2 == pytest.approx(2.0 * loss)
    assert np.sign(huber_residual(r, c)).tolist() == np.sign(r).tolist()


def test_plausible_range_leaves_a_well_posed_fit_alone():
    # speeds 5-11 m/s tell CdA from C_rr; the truth is inside the road range, so the soft
    # bounds must not move the fit at all
    t, v, a, slope, p = ride(3000, 8.0, 3.0)
    free, _ = fit_power(t, v, a, slope, p, START)
    boxed, _ = fit_power(t, v, a, slope, p, START, shape_prior=plausible_range('road'))
    assert free[:2] == pytest.approx([0.30, 0.005], rel=0.1)
    assert boxed == pytest.approx(free, rel=1e-9)


def test_plausible_range_stops_a_steady_speed_fit_running_off_along_the_cda_crr_ridge():
    # at a nearly steady 6.5 m/s, ½ ρ CdA v² and m g C_rr are almost the same regressor; a
    # meter offset falling 15 W per 0.4 m/s above the mean speed sends the free fit to the hard
    # bound CdA 0.15 m² with a C_rr of a gravel track. Scored on a faster ride (11 ± 1.5 m/s)
    t, v, a, slope, p = ride(3600, 6.5, 0.4, offset_w=lambda s: -15.0 * (s - 6.5) / 0.4)
    later = ride(1800, 11.0, 1.5, seed=1)
    road = plausible_range('road')
    free, _ = fit_power(t, v, a, slope, p, START)
    boxed, _ = fit_power(t, v, a, slope, p, START, shape_prior=road)
    assert free[0] < road[0][0] - road[0][2] and free[1] > road[1][1] + road[1][2]
    assert road[0][0] - road[0][2] <= boxed[0] and boxed[1] <= road[1][1] + road[1][2]
    held_free, held_boxed = power_rmse(free, *later), power_rmse(boxed, *later)
    assert held_boxed < 0.6 * held_free


def test_huber_loss_recovers_cda_and_crr_despite_drafting_windows():
    # a solo ride with 6 sheltered stretches of 2.5 min (meter at 55 % of the solo power): least
    # squares pulls CdA down to explain them, the Huber loss keeps to the solo windows
    t, v, a, slope, p = ride(3600, 8.0, 3.0)
    drafted = np.zeros(len(t), dtype=bool)
    for start in range(300, 3600, 600):
        drafted[start:start + 150] = True
    p = np.where(drafted, 0.55 * p, p)
    ls, _ = fit_power(t, v, a, slope, p, START)
    hub, _ = fit_power(t, v, a, slope, p, START, huber_w=20.0)
    solo = ~drafted
    assert abs(hub[0] - TRUE[0]) < 0.5 * abs(ls[0] - TRUE[0])
    assert hub[0] == pytest.approx(TRUE[0], rel=0.12)
    assert power_rmse(hub, t[solo], v[solo], a[solo], slope[solo], p[solo]) < power_rmse(
        ls, t[solo], v[solo], a[solo], slope[solo], p[solo])


def test_validation_refuses_a_jobs_count_below_one(tmp_path, capsys):
    from nodes.rides.validation import main
    assert main(['--offline', '--jobs', '0', '--cache', str(tmp_path)]) == 2
    assert 'error: --jobs must be at least 1' in capsys.readouterr().err
    assert not any(tmp_path.iterdir())           # nothing located, nothing written
