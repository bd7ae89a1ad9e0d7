"""Cycling profiles: the behavioural rider model of section 2.5.3 and route-based profiles.

The rider prefers a constant *nominal* power rather than a constant speed. The nominal power
is the power that cruises at the comfort speed v_c on a flat road with no wind (zero
acceleration): P_nom = F_res(v_c, 0) v_c / η_t (2.2)/(2.59). The power as a function of speed
(a parametrisation P_c = f(v), as the sheet describes) has four regimes (for an e-bike the
rider's nominal power is the share that cruises at v_c together with the pedal assistance):

- v < v_min (steep climbs): push harder than nominal, rising linearly from P_nom at v_min to
  P_climb at v_min/2 and held there below (P_climb = ``cyclist.climb_power_fraction`` × CP);
- v_min ≤ v ≤ v_c: nominal power;
- v_c < v ≤ v_feared: stop pedalling (coast); the power tapers linearly to zero over
  ``COAST_BAND_MPS`` above v_c so that cruising at v_c does not chatter;
- v > v_feared (steep descents): brake to hold v_feared.

:func:`route_profile` integrates the rider forward in time over a route given as distance
and elevation (the forward, physically causal use of the model, "Backward and forward use"):
F_p = η_t (P_c + P_assist) / max(v, v_launch), m_t dv/dt = F_p - F_res(v, α(s)) (2.1), with
v_launch = 1 m/s bounding the pedal force at start, v ≥ 0.5 m/s (the rider walks rather than
stops on a wall). It returns t, v and slope samples for :func:`energy_models.simulate`.

Grade from noisy elevation (:func:`grade_from_elevation`), used for routes and recorded rides:
GPS altitude has metre-level noise and spikes, and differentiating it sample by sample gives
grades of ±50 %. The robust derivation works in the distance domain, where the road is:

1. despike: Hampel filter (running median ± 3 scaled MADs over ±5 samples, spikes of at
   least 2 m replaced by the median), for dense recordings only (median sample spacing
   below 30 m; the points of a planned route are not samples of a noisy sensor);
2. elevation changes recorded while standing still (distance advancing less than 0.5 m:
   barometric drift, GPS wander at a stop) are removed as an offset from everything after,
   so stops create no grade; resample onto a uniform distance grid (``step_m``, 5 m);
3. smooth with a triangular kernel of ``window_m`` (two box filters of window_m/2, 100 m by
   default: longer than GPS altitude noise correlation, shorter than road grade changes);
4. grade = central difference of the smoothed elevation, clipped to ±``max_grade`` (25 %);
5. interpolate back to the sample distances; slope α = atan(grade).
"""
import math

import numpy as np

from .params import FLOAT, Param

COAST_BAND_MPS = 0.5
V_LAUNCH_MPS = 1.0
V_WALK_MPS = 0.5

PARAMETERS = (
    Param('cyclist.comfort_speed_mps', FLOAT, 7.5, 'm/s', 1.0, 20.0,
          'comfort speed v_c (2.5.3): nominal power cruises at it on the flat (27 km/h)'),
    Param('cyclist.min_speed_mps', FLOAT, 4.0, 'm/s', 0.5, 15.0,
          'below this speed (climbs) the rider pushes harder than nominal (14.4 km/h)'),
    Param('cyclist.feared_speed_mps', FLOAT, 15.0, 'm/s', 2.0, 40.0,
          'above this speed (descents) the rider brakes (54 km/h)'),
    Param('cyclist.climb_power_fraction', FLOAT, 1.0, '-', 0.2, 2.0,
          'power on steep climbs as a fraction of CP (at v_min/2 and below)'),
)


def nominal_power(road, comfort_speed_mps, efficiency):
    """P_nom = F_res(v_c, α = 0) v_c / η_t [W]: cruising at the comfort speed on the flat."""
    f = float(road.resistance(np.array([comfort_speed_mps]), 0.0, 0.0)[0])
    return f * comfort_speed_mps / efficiency


def behaviour_power(speed_mps, p_nom, comfort_mps, min_mps, p_climb):
    """Rider power P_c = f(v) [W] of the behavioural model (regimes in the module docstring)."""
    v = np.asarray(speed_mps, dtype=float)
    climb_x = np.clip((min_mps - v) / (0.5 * min_mps), 0.0, 1.0)
    p = p_nom + (max(p_climb, p_nom) - p_nom) * climb_x
    taper = np.clip(1.0 - (v - comfort_mps) / COAST_BAND_MPS, 0.0, 1.0)
    return np.where(v > comfort_mps, p_nom * taper, p)


def regime(speed_mps, comfort_mps, min_mps, feared_mps):
    """Regime code per speed: 0 brake (> feared), 1 coast, 2 nominal, 3 climb (< v_min)."""
    v = np.asarray(speed_mps, dtype=float)
    return np.select([v > feared_mps, v > comfort_mps, v >= min_mps], [0, 1, 2], 3).astype(
        np.int8)


# ----------------------------------------------------------------- robust grade


def moving_average(x, width):
    """Centred moving average over ``width`` samples (odd), shrinking at the ends."""
    x = np.asarray(x, dtype=float)
    width = max(1, int(width) | 1)
    if width == 1 or len(x) < 2:
        return x.copy()
    half = width // 2
    c = np.concatenate(([0.0], np.cumsum(x)))
    idx = np.arange(len(x))
    lo = np.maximum(idx - half, 0)
    hi = np.minimum(idx + half + 1, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def hampel(x, half_window=5, n_sigma=3.0, min_jump=0.0):
    """Hampel filter: outliers replaced by the running median; returns (filtered, mask).

    A sample is an outlier when it is farther than ``n_sigma`` scaled MADs (1.4826 MAD) and
    ``min_jump`` from the median over ±``half_window`` samples.
    """
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 3:
        return x.copy(), np.zeros(n, dtype=bool)
    k = min(half_window, (n - 1) // 2)
    padded = np.pad(x, k, mode='edge')
    win = np.lib.stride_tricks.sliding_window_view(padded, 2 * k + 1)
    med = np.median(win, axis=1)
    mad = 1.4826 * np.median(np.abs(win - med[:, None]), axis=1)
    dev = np.abs(x - med)
    bad = (dev > n_sigma * mad) & (dev > min_jump)
    return np.where(bad, med, x), bad


def grade_from_elevation(distance_m, elevation_m, window_m=100.0, step_m=5.0, max_grade=0.25,
                         despike=True):
    """Robust road grade (rise/run) at each sample from noisy elevation (module docstring)."""
    d = np.asarray(distance_m, dtype=float)
    grid, g = grade_profile(d, elevation_m, window_m, step_m, max_grade, despike)
    if grid is None:
        return np.zeros(len(d))
    return np.interp(np.where(np.isfinite(d), d, grid[0]), grid, g)


def grade_profile(distance_m, elevation_m, window_m=100.0, step_m=5.0, max_grade=0.25,
                  despike=True):
    """(distance grid [m], grade on it) of :func:`grade_from_elevation`; (None, None) if none.

    The grid resolves grade changes between sparse route points, which an interpolation of
    the grade at the points would blur.
    """
    d = np.asarray(distance_m, dtype=float)
    z = np.asarray(elevation_m, dtype=float)
    n = len(d)
    ok = np.isfinite(d) & np.isfinite(z)
    if n < 2 or ok.sum() < 2:
        return None, None
    d_ok, z_ok = d[ok], z[ok]
    steps = np.abs(np.diff(d_ok))
    dense = np.median(steps[steps > 0]) < 30.0 if (steps > 0).any() else False
    if despike and dense:           # spikes are single samples of a dense recording only
        z_ok, _ = hampel(z_ok, 5, 3.0, 2.0)
    still = np.abs(np.diff(d_ok)) < 0.5
    z_ok = z_ok - np.concatenate(([0.0], np.cumsum(np.where(still, np.diff(z_ok), 0.0))))
    order = np.argsort(d_ok, kind='stable')
    d_ok, z_ok = d_ok[order], z_ok[order]
    uniq, inv = np.unique(d_ok, return_inverse=True)
    if len(uniq) < 2 or uniq[-1] - uniq[0] < step_m:
        return None, None
    z_u = np.bincount(inv, weights=z_ok) / np.bincount(inv)
    grid = np.arange(uniq[0], uniq[-1] + step_m, step_m)
    zg = np.interp(grid, uniq, z_u)
    box = max(1, int(round(0.5 * window_m / step_m)))
    zs = moving_average(moving_average(zg, box), box)
    return grid, np.clip(np.gradient(zs, grid), -max_grade, max_grade)


# ----------------------------------------------------------------- forward route profile


def _behaviour(pt):
    cfg = pt.cfg
    v_c = cfg['cyclist.comfort_speed_mps']
    p_nom = nominal_power(pt.road, v_c, pt.efficiency)
    if getattr(pt, 'assist_power', None) is not None:
        # e-bike: the rider's nominal power is the share that, with the pedal assistance,
        # cruises at v_c: p + min((1 - u)/u p, P_cap(v_c)) = P_nom
        u = pt.rider_share
        p_nom = max(u * p_nom, p_nom - float(pt.assist_limit(np.array([v_c]))[0]))
    return dict(p_nom=p_nom, comfort=cfg['cyclist.comfort_speed_mps'],
                v_min=cfg['cyclist.min_speed_mps'], feared=cfg['cyclist.feared_speed_mps'],
                p_climb=cfg['cyclist.climb_power_fraction'] * cfg['cyclist.critical_power_w'])


def route_profile(powertrain, distance_m, elevation_m, *, dt_s=1.0, v0_mps=0.0,
                  grade_window_m=20.0, despike=False, max_duration_s=24 * 3600.0):
    """Speed/power profile of the behavioural rider over a route (forward integration).

    ``powertrain``: a :class:`~energy_models.bicycle.Bicycle` or ``Ebike`` (an e-bike adds its
    pedal-assist power, ``Ebike.assist_power``, with the constant ``ebike.rider_share`` also
    in on-demand mode: the EMS acts when the profile is simulated backward). Route: distance_m
    (increasing) and elevation_m samples; ``grade_window_m``/``despike`` as in
    :func:`grade_from_elevation` (use 100 m and despiking for recorded, noisy elevation; 0 for
    the exact piecewise-linear route, with no grade clip). Returns a dict of per-sample
    arrays: t_s, speed_mps, slope_rad (for
    :func:`energy_models.simulate`), distance_m, elevation_m, cyclist_power_w (the behaviour's
    power), assist_power_w, regime (see :func:`regime`; 0 where the rider braked). Power and
    regime at sample k hold over the step that starts there.
    """
    d = np.asarray(distance_m, dtype=float)
    z = np.asarray(elevation_m, dtype=float)
    if len(d) < 2 or not np.all(np.diff(d) >= 0) or d[-1] <= d[0]:
        raise ValueError('route distance_m must be increasing with at least 2 samples')
    grid, grade = grade_profile(d, z, window_m=max(grade_window_m, 0.0), despike=despike,
                                max_grade=1.0)
    if grid is None:
        grid, grade = d[[0, -1]], np.zeros(2)
    b = _behaviour(powertrain)
    road = powertrain.road
    eta = powertrain.efficiency
    m_t = road.inertial_mass_kg
    assist = getattr(powertrain, 'assist_power', None)
    s, v, t = float(d[0]), float(v0_mps), 0.0
    ts, vs, ss, ps, pa, rg = [t], [v], [s], [], [], []
    n_max = int(max_duration_s / dt_s) + 1
    for _ in range(n_max):
        alpha = math.atan(float(np.interp(s, grid, grade)))
        p_c = float(behaviour_power(v, b['p_nom'], b['comfort'], b['v_min'], b['p_climb']))
        p_a = float(assist(np.array([p_c]), np.array([v]))[0]) if assist else 0.0
        f_p = eta * (p_c + p_a) / max(v, V_LAUNCH_MPS)
        f_res = float(road.resistance(np.array([v]), alpha)[0])     # configured wind
        v_new = v + (f_p - f_res) / m_t * dt_s
        code = int(regime(v, b['comfort'], b['v_min'], b['feared']))
        if v_new > b['feared']:
            v_new = max(b['feared'], min(v, v_new))      # brake to hold the feared speed
            code = 0
        v_new = max(v_new, V_WALK_MPS)
        s_new = s + 0.5 * (v + v_new) * dt_s
        ps.append(p_c)
        pa.append(p_a)
        rg.append(code)
        if s_new >= d[-1]:
            frac = (d[-1] - s) / (s_new - s)
            t += frac * dt_s
            v = v + frac * (v_new - v)
            ts.append(t)
            vs.append(v)
            ss.append(float(d[-1]))
            break
        s, v, t = s_new, v_new, t + dt_s
        ts.append(t)
        vs.append(v)
        ss.append(s)
    else:
        raise ValueError(f'route not finished within {max_duration_s:g} s')
    ps.append(ps[-1])
    pa.append(pa[-1])
    rg.append(rg[-1])
    s_arr = np.array(ss)
    v_arr = np.array(vs)
    return dict(t_s=np.array(ts), speed_mps=v_arr,
                slope_rad=np.arctan(np.interp(s_arr, grid, grade)), distance_m=s_arr,
                elevation_m=np.interp(s_arr, d, z), cyclist_power_w=np.array(ps),
                assist_power_w=np.array(pa),
                regime=np.array(rg, dtype=np.int8))


# ----------------------------------------------------------------- recorded-ride reconciliation


def solve_pentadiagonal_spd(diag, off1, off2, rhs):
    """Solve A x = rhs for a symmetric positive definite pentadiagonal A (banded LDLᵀ).

    ``diag`` (n), ``off1`` (n-1) and ``off2`` (n-2) are the main and the first two upper
    diagonals. O(n) numpy-only elimination (a Python loop: ~0.1 s for 10⁵ unknowns).
    """
    n = len(diag)
    d = [float(x) for x in diag]
    e = [float(x) for x in off1] + [0.0, 0.0]
    f = [float(x) for x in off2] + [0.0, 0.0, 0.0]
    dd, l1, l2 = [0.0] * n, [0.0] * (n + 2), [0.0] * (n + 2)
    for i in range(n):                  # A = L D Lᵀ, L unit lower triangular of bandwidth 2
        if i >= 2:
            l2[i] = f[i - 2] / dd[i - 2]
        if i >= 1:
            l1[i] = (e[i - 1] - (l2[i] * l1[i - 1] * dd[i - 2] if i >= 2 else 0.0)) / dd[i - 1]
        dd[i] = d[i] - (l1[i] ** 2 * dd[i - 1] if i >= 1 else 0.0) \
            - (l2[i] ** 2 * dd[i - 2] if i >= 2 else 0.0)
    y = [float(x) for x in rhs]
    for i in range(1, n):
        y[i] -= l1[i] * y[i - 1] + (l2[i] * y[i - 2] if i >= 2 else 0.0)
    x = [y[i] / dd[i] for i in range(n)]
    for i in range(n - 2, -1, -1):
        x[i] -= l1[i + 1] * x[i + 1] + (l2[i + 2] * x[i + 2] if i + 2 < n else 0.0)
    return np.array(x)


def whittaker(y, weights, lam):
    """Whittaker-Eilers smoother: argmin Σ w (y - x)² + λ Σ (Δ²x)² (second differences)."""
    y = np.asarray(y, dtype=float)
    w = np.asarray(weights, dtype=float)
    n = len(y)
    if n < 3:
        return y.copy()
    # DᵀD of the second-difference operator: bands (1,-4,6,-4,1) with edge corrections
    d0 = np.full(n, 6.0)
    d0[[0, -1]] = 1.0
    d0[[1, -2]] = 5.0
    d1 = np.full(n - 1, -4.0)
    d1[[0, -1]] = -2.0
    d2 = np.ones(n - 2)
    return solve_pentadiagonal_spd(w + lam * d0 + 1e-9, lam * d1, lam * d2, w * y)


ELEVATION_PARAMETERS = dict(
    step_m=5.0,             # distance grid of the smoother
    smoothing_m=10.0,       # Whittaker length of the profile at noise_ref_m: λ = (L / step_m)^4
    noise_ref_m=0.15,       # elevation noise of a barometric altimeter (per 5 m cell)
    max_smoothing_m=60.0,   # the length grows as sqrt(noise / noise_ref_m) up to this
    detection_m=40.0,       # Whittaker length of the robust pass that finds steps/outliers
    baro_sigma_m=1.0,       # noise of a barometric altitude (0.2 m resolution, ~1 m wander)
    gps_sigma_m=5.0,        # noise of a GPS altitude
    outlier_sigmas=4.0,     # Tukey biweight cut-off in robust standard deviations
    min_scale_m=1.0,        # floor of the robust residual scale
    iterations=4,           # reweighting passes
    max_grade=0.2,          # steepest grade kept (20 %: steep streets; sustained roads ≤ 15 %)
    drift_m=1000.0,         # length over which grade clipping is re-anchored to the data
    rise_window_s=15.0,     # a rise faster than this ...
    max_rise_m=15.0,        # ... of more than this (≈ 1 kW for 15 s + the kinetic energy of
                            # 30 km/h for 85 kg) is no climb a rider can make: an excursion
)


def impossible_rises(t_s, elevation_m, window_s=15.0, max_rise_m=15.0):
    """Mask of samples inside rises of more than ``max_rise_m`` within ``window_s``.

    A rider's climb rate is bounded by power: ~1 kW for 15 s lifts 85 kg by 18 m at most with
    the kinetic energy of 30 km/h converted, and nobody climbs that in a pedalling race. The
    mask covers each such rise and as long again after it (the way back of an excursion).
    """
    t = np.asarray(t_s, dtype=float)
    z = np.asarray(elevation_m, dtype=float)
    n = len(t)
    bad = np.zeros(n, dtype=bool)
    ok = np.isfinite(t) & np.isfinite(z)
    if ok.sum() < 3:
        return bad
    idx = np.flatnonzero(ok)
    tt, zz = t[ok], z[ok]
    j = np.searchsorted(tt, tt + window_s, side='right') - 1
    # highest point within the window ahead of each sample
    run_max = np.array([zz[i:k + 1].max() for i, k in enumerate(j)]) if len(tt) < 2000 else \
        _window_max(zz, j)
    start = np.flatnonzero(run_max - zz > max_rise_m)
    for i in start:
        stop = np.searchsorted(tt, tt[i] + 2 * window_s, side='right')
        bad[idx[i:stop]] = True
    return bad


def _window_max(x, j):
    """max(x[i..j[i]]) for non-decreasing j (sparse table, O(n log n))."""
    n = len(x)
    table = [x]
    k = 1
    while 2 * k <= n:
        prev = table[-1]
        table.append(np.maximum(prev[:-k], prev[k:]))
        k *= 2
    i = np.arange(n)
    length = np.maximum(j - i + 1, 1)
    lev = np.floor(np.log2(length)).astype(int)
    out = np.empty(n)
    for level in np.unique(lev):
        sel = lev == level
        span = 1 << level
        out[sel] = np.maximum(table[level][i[sel]], table[level][j[sel] - span + 1])
    return out


def fuse_elevation(distance_m, elevation_m, gps_elevation_m=None, *, t_s=None, params=None):
    """Elevation [m] at each sample from barometric/GPS altitude and distance (robust).

    Works in the distance domain, where the road is: samples are binned onto a ``step_m``
    grid (a stop collapses into one cell, so drift while standing gives no grade). With
    ``t_s``, samples inside rises no rider can climb (:func:`impossible_rises`) are left
    out first. A Whittaker-Eilers smoother (second-difference penalty, length
    ``detection_m``) fits the cells, weighted by count / σ² of each source (barometric
    ``baro_sigma_m``, GPS ``gps_sigma_m``), and is re-fitted ``iterations`` times with
    Tukey biweights (cut-off ``outlier_sigmas`` × the residuals' robust scale, at least
    ``min_scale_m``), so that steps and excursions that the road cannot make get zero weight
    instead of bending the profile; each rejected run is widened by half ``detection_m`` on
    both sides (the flanks of an excursion are part of it). The profile is then the
    Whittaker fit with those weights and the shorter length ``smoothing_m``
    (λ = (length / step)⁴; 10 m on a 5 m grid passes grade changes over ~100 m, which
    climbs and rollers have), lengthened as sqrt(σ / ``noise_ref_m``) (at most
    ``max_smoothing_m``) when the noise σ of the cells (robust scale of their second
    differences / √6) is above that of a barometric altimeter, e.g. for GPS altitude.
    Finally the grade is clipped to ±``max_grade`` and re-integrated, with the offset that
    clipping builds up removed over ``drift_m``. Returns (elevation at the samples,
    diagnostics dict); NaN elevation where no source exists.
    """
    p = dict(ELEVATION_PARAMETERS, **(params or {}))
    d = np.asarray(distance_m, dtype=float)
    sources = [(np.asarray(elevation_m, dtype=float), p['baro_sigma_m'])]
    if gps_elevation_m is not None:
        sources.append((np.asarray(gps_elevation_m, dtype=float), p['gps_sigma_m']))
    diag = dict(rejected_cells=0, clipped_cells=0, cells=0, impossible_rise_samples=0,
                noise_m=None, smoothing_m=None)
    okd = np.isfinite(d)
    if okd.sum() < 2 or not any((np.isfinite(z) & okd).sum() >= 2 for z, _ in sources):
        return np.full(len(d), np.nan), diag
    d0 = np.nanmin(d)
    step = p['step_m']
    ncell = int((np.nanmax(d) - d0) // step) + 1
    if ncell < 3:
        z = sources[0][0]
        return np.full(len(d), np.nanmedian(z) if np.isfinite(z).any() else np.nan), diag
    wsum = np.zeros(ncell)
    ysum = np.zeros(ncell)
    rises = np.zeros(len(d), dtype=bool)
    if t_s is not None:
        rises = impossible_rises(t_s, sources[0][0], p['rise_window_s'], p['max_rise_m'])
    diag['impossible_rise_samples'] = int(rises.sum())
    for z, sig in sources:
        ok = okd & np.isfinite(z) & ~rises
        k = ((d[ok] - d0) // step).astype(int)
        wsum += np.bincount(k, minlength=ncell) / sig ** 2
        ysum += np.bincount(k, weights=z[ok], minlength=ncell) / sig ** 2
    has = wsum > 0
    grid = d0 + step * (np.arange(ncell) + 0.5)
    y = np.interp(grid, grid[has], ysum[has] / wsum[has])
    w0 = np.where(has, wsum, 0.0)
    w0 = w0 / max(np.median(w0[has]), 1e-12)
    lam_detect = (p['detection_m'] / step) ** 4
    w = w0.copy()
    x = whittaker(y, w, lam_detect)
    for _ in range(int(p['iterations'])):
        r = y - x
        scale = max(1.4826 * np.median(np.abs(r[has])), p['min_scale_m'])
        u = r / (p['outlier_sigmas'] * scale)
        w = w0 * np.where(np.abs(u) < 1.0, (1.0 - u ** 2) ** 2, 0.0)
        x = whittaker(y, w + 1e-6 * w0, lam_detect)
    # the flanks of a rejected excursion are suspect too: widen each rejected run by half the
    # detection length on both sides
    bad = (w < 0.05 * w0) & has
    half = max(1, int(round(0.5 * p['detection_m'] / step)))
    if bad.any():
        bad = np.convolve(bad.astype(float), np.ones(2 * half + 1), mode='same') > 0
        w = np.where(bad, 0.0, w)
    # the profile itself: the same weights, the shorter length (road features kept), longer
    # for noisier sources: λ ∝ σ² of the noise, i.e. the length ∝ sqrt(σ)
    keep = has & (w > 0.05 * w0)
    dd = np.diff(y[keep], 2) if keep.sum() > 10 else np.zeros(1)
    noise = 1.4826 * float(np.median(np.abs(dd - np.median(dd)))) / np.sqrt(6.0)
    length = float(np.clip(p['smoothing_m'] * np.sqrt(max(noise, 1e-9) / p['noise_ref_m']),
                           p['smoothing_m'], p['max_smoothing_m']))
    diag.update(noise_m=round(noise, 3), smoothing_m=round(length, 1))
    x = whittaker(y, w + 1e-6 * w0, (length / step) ** 4)
    diag['cells'] = int(has.sum())
    diag['rejected_cells'] = int(((w < 1e-3 * w0) & has).sum())
    g = np.diff(x) / step
    clip = np.abs(g) > p['max_grade']
    diag['clipped_cells'] = int(clip.sum())
    if clip.any():
        xc = x[0] + np.concatenate(([0.0], np.cumsum(np.clip(g, -p['max_grade'],
                                                             p['max_grade']) * step)))
        box = max(1, int(round(p['drift_m'] / step)) | 1)
        xc = xc + moving_average(x - xc, box)
        # the re-anchoring may steepen again a little: clip once more without re-anchoring
        g2 = np.clip(np.diff(xc) / step, -p['max_grade'], p['max_grade'])
        x = xc[0] + np.concatenate(([0.0], np.cumsum(g2 * step)))
    out = np.interp(np.where(okd, d, d0), grid, x)
    return np.where(okd, out, np.nan), diag


def reconcile_speed(t_s, speed_mps, distance_m, window_s=60.0, max_ratio=1.25):
    """Recorded speed scaled so that its integral follows the recorded distance.

    Head units record ``speed`` and ``distance`` from the same wheel sensor or GPS, but speed
    is often filtered, rounded or lagged, so that its integral drifts from the distance (2 %
    short on some files). The ratio Δdistance / ∫speed dt over a centred ``window_s`` window
    (bounded to [1/max_ratio, max_ratio]) rescales the speed; the shape of the speed within a
    window is kept. Returns (speed, overall ratio before correction). Without a usable
    distance the speed is returned unchanged with ratio NaN.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    s = np.asarray(distance_m, dtype=float)
    n = len(t)
    if n < 3 or not np.isfinite(s).all() or not np.isfinite(v).all():
        return v.copy(), float('nan')
    dt = np.diff(t)
    seg = np.concatenate(([0.0], 0.5 * (v[1:] + v[:-1]) * dt))
    ci = np.cumsum(seg)                       # ∫ v dt
    ds_total, ci_total = s[-1] - s[0], ci[-1]
    if ci_total <= 0 or ds_total <= 0:
        return v.copy(), float('nan')
    lo = np.searchsorted(t, t - window_s / 2)
    hi = np.minimum(np.searchsorted(t, t + window_s / 2, side='right') - 1, n - 1)
    num = s[hi] - s[lo]
    den = ci[hi] - ci[lo]
    ratio = np.where(den > 1.0, num / np.where(den > 1.0, den, 1.0), ds_total / ci_total)
    ratio = np.clip(ratio, 1.0 / max_ratio, max_ratio)
    return v * ratio, float(ds_total / ci_total)


EARTH_RADIUS_M = 6371008.8


def track_heading(lat_deg, lon_deg, distance_m, span_m=10.0):
    """(u_E, u_N) unit vectors of the travel direction per sample, or None without positions.

    The heading of each sample is the direction from the position ``span_m`` of (recorded)
    distance before it to the one ``span_m`` after it on a local east/north plane, so GPS
    jitter at a few metres does not turn it; samples without a defined direction (stops,
    missing fixes) take the nearest defined one. None when fewer than half the samples have
    a position.
    """
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if len(lat) < 3 or ok.mean() < 0.5:
        return None
    idx = np.arange(len(lat))
    lat = np.interp(idx, idx[ok], lat[ok])
    lon = np.interp(idx, idx[ok], lon[ok])
    x = np.radians(lon) * EARTH_RADIUS_M * np.cos(np.radians(np.median(lat)))
    y = np.radians(lat) * EARTH_RADIUS_M
    d = np.maximum.accumulate(np.nan_to_num(np.asarray(distance_m, dtype=float)))
    lo = np.searchsorted(d, d - span_m)
    hi = np.clip(np.searchsorted(d, d + span_m, side='right') - 1, 0, len(d) - 1)
    dx, dy = x[hi] - x[lo], y[hi] - y[lo]
    n = np.hypot(dx, dy)
    good = n > 0.2 * span_m
    if good.sum() < 2:
        return None
    ue = np.where(good, dx / np.where(good, n, 1.0), np.nan)
    un = np.where(good, dy / np.where(good, n, 1.0), np.nan)
    pos = np.flatnonzero(good)
    near = pos[np.clip(np.searchsorted(pos, idx), 0, len(pos) - 1)]
    prev = pos[np.clip(np.searchsorted(pos, idx) - 1, 0, len(pos) - 1)]
    near = np.where(np.abs(prev - idx) < np.abs(near - idx), prev, near)
    return ue[near], un[near]
