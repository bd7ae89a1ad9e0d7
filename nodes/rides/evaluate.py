"""Recorded rides through the models: cleaning, estimator run, power-meter check.

:func:`prepare_ride` makes the samples fit for the estimator (each step is counted in
``notes``):
1. time: sorted, repeated/backward stamps dropped; gaps longer than ``max_gap_s`` (auto-pause,
   stops with the recorder paused, dropouts) split the ride into segments;
2. speed: the recorded speed, else d(distance)/dt, else from positions; NaN filled by
   interpolation; GPS spikes removed by a Hampel filter (±3 samples, 4 MADs, at least 2 m/s) and
   by bounds (0..25 m/s, |accel| ≤ 5 m/s²); speeds derived from positions get a 3-sample
   centred mean;
3. distance: the recorded (monotone, wheel sensor or GPS) distance, else the path of the
   positions, else the integral of speed; a recorded speed is rescaled so that its integral
   follows that distance over 60 s windows
   (:func:`energy_models.cycling_profile.reconcile_speed`);
4. elevation and grade: :func:`energy_models.cycling_profile.fuse_elevation` (robust
   Whittaker smoother on a 5 m distance grid, Tukey weights from a 40 m pass that reject steps
   and excursions, 10 m final length, grade clipped to ±20 %) of the altitude read
   ``altitude_lag_s`` (``bicycle.altitude_lag_s``, 3 s; ``fit ride`` fits it) later
   (the filtered pressure of barometric altimeters lags the road), grade = dz/ds;
5. power meter: NaN where missing, negative or above 2500 W (dropouts and spikes fall back to
   the backward estimate for those samples); cadence above 200 rpm is dropped.

:func:`evaluate_ride` runs the configured bicycle over the segments (state carried across,
the rider recovering over each pause by :meth:`Bicycle.rest`), and :func:`compare_power`
compares the estimated mechanical power with the power meter on fixed 30 s windows (bias,
RMSE, Pearson correlation).
"""
from dataclasses import dataclass, field
import datetime as _dt
from pathlib import Path

import numpy as np

from energy_models import build_powertrain, simulate
from energy_models.cycling_fit import tail_wind
from energy_models.cycling_profile import (ELEVATION_PARAMETERS, fuse_elevation, hampel,
                                           moving_average, reconcile_speed, track_heading)
from energy_models.summary import add_totals, summary as _summary
from nodes.common.config import load_config
from nodes.rides.profiles import critical_power_from_ride, file_defaults as _file_defaults, \
    ftp_of, indoor_reason
from nodes.rides.readers import (FIELDS, fill_gaps, MAX_ACCEL_MPS2, MAX_CADENCE_RPM,
                                 MAX_POWER_W, MAX_SPEED_MPS, path_distance, read_ride, RPM)


ALTITUDE_LAG_S = 3.0    # barometric altimeters lag the road by 2-4 s (filtered pressure)


@dataclass
class PreparedRide:
    """Cleaned samples ready for :func:`energy_models.simulate`, split at pauses."""

    t_s: np.ndarray
    speed_mps: np.ndarray
    slope_rad: np.ndarray
    distance_m: np.ndarray
    elevation_m: np.ndarray
    power_w: np.ndarray
    cadence_radps: np.ndarray
    segments: list                     # (start, stop) sample index pairs, stop exclusive
    notes: dict = field(default_factory=dict)
    heading: tuple = None              # (u_E, u_N) travel direction per sample, or None
    heart_rate_bpm: np.ndarray = None  # recorded heart rate per sample (raw), or None

    def tail_wind_mps(self, wind):
        """Along-track wind [m/s] per sample of ``wind`` = (speed [m/s], from [deg]), or None.

        None when no wind is given; ValueError when the ride has no positions (no heading).
        """
        if wind is None or not wind[0]:
            return None
        if self.heading is None:
            raise ValueError('a wind needs the positions of the ride (the heading): none here')
        return tail_wind(float(wind[0]), float(wind[1]), self.heading)

    def measured(self, sl=slice(None)):
        """Measured-signal dict for a slice (only the signals the ride has)."""
        out = {}
        if np.isfinite(self.power_w).any():
            out['cyclist_power_w'] = self.power_w[sl]
        if np.isfinite(self.cadence_radps).any():
            out['cadence_radps'] = self.cadence_radps[sl]
        return out


def prepare_ride(ride, max_gap_s=10.0, elevation_params=None, speed_window=3,
                 altitude_lag_s=ALTITUDE_LAG_S):
    """Clean a :class:`Ride` (steps in the module docstring) into a :class:`PreparedRide`."""
    notes = {}
    t = np.asarray(ride.t_s, dtype=float)
    keep = np.isfinite(t)
    order = np.argsort(np.where(keep, t, np.inf), kind='stable')[:int(keep.sum())]
    t = t[order]
    mono = np.concatenate(([True], np.diff(t) > 0))
    while not mono.all():                       # drop repeated / backward stamps
        order, t = order[mono], t[mono]
        mono = np.concatenate(([True], np.diff(t) > 0))
    notes['dropped_stamps'] = int(len(ride) - len(t))
    if len(t) < 2:
        raise ValueError(f'{ride.source}: fewer than 2 usable samples')
    cols = {k: np.asarray(getattr(ride, k), dtype=float)[order] for k in FIELDS}
    # speed
    spd = cols['speed_mps']
    dist = cols['distance_m']
    derived = False
    if np.isfinite(spd).mean() < 0.5:
        if np.isfinite(dist).mean() >= 0.5:
            dd = np.diff(fill_gaps(dist))
        else:
            dd = np.diff(path_distance(cols['lat_deg'], cols['lon_deg']))
        mid = dd / np.diff(t)
        spd = np.concatenate(([mid[0]], 0.5 * (mid[:-1] + mid[1:]), [mid[-1]]))
        derived = True
    notes['speed_source'] = 'derived' if derived else 'recorded'
    bad = ~np.isfinite(spd) | (spd < 0) | (spd > MAX_SPEED_MPS)
    spd = np.where(bad, np.nan, spd)
    notes['speed_filled'] = int(bad.sum())
    spd = fill_gaps(spd)
    if not np.isfinite(spd).any():
        raise ValueError(f'{ride.source}: no speed, distance or position data')
    spd, spikes = hampel(spd, 3, 4.0, 2.0)
    accel = np.abs(np.diff(spd)) / np.diff(t)
    # a lone sample with an impossible acceleration into and out of it is a spike
    lone = np.zeros(len(spd), dtype=bool)
    lone[1:-1] = (accel[:-1] > MAX_ACCEL_MPS2) & (accel[1:] > MAX_ACCEL_MPS2)
    spd = fill_gaps(np.where(lone, np.nan, spd))
    notes['speed_spikes'] = int(spikes.sum() + lone.sum())
    spd = moving_average(spd, speed_window + (2 if derived else 0))
    spd = np.clip(spd, 0.0, MAX_SPEED_MPS)
    # distance, and the speed reconciled with it
    if np.isfinite(dist).mean() >= 0.5:
        dist, notes['distance_jumps'] = bound_distance_steps(t, fill_gaps(dist), spd)
        dist = np.maximum.accumulate(dist)
        notes['distance_source'] = 'recorded'
    elif np.isfinite(cols['lat_deg']).mean() >= 0.5:
        dist, notes['distance_jumps'] = bound_distance_steps(
            t, path_distance(cols['lat_deg'], cols['lon_deg']), spd)
        notes['distance_source'] = 'positions'
    else:
        dist = np.concatenate(([0.0], np.cumsum(0.5 * (spd[:-1] + spd[1:]) * np.diff(t))))
        notes['distance_source'] = 'speed integral'
    if not derived and notes['distance_source'] != 'speed integral':
        spd, ratio = reconcile_speed(t, spd, dist)
        notes['speed_distance_ratio'] = None if not np.isfinite(ratio) else round(ratio, 5)
    # pauses split the ride: nothing is integrated across them
    gaps = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    bounds = np.concatenate(([0], gaps, [len(t)]))
    # elevation: robust fusion in the distance domain, grade within road limits, per moving
    # segment (across a pause the recorded distance and altitude need not agree: a step there
    # would be smoothed into the grade of the samples before and after it)
    ele = cols['elevation_m']
    if np.isfinite(ele).sum() >= 2:
        if altitude_lag_s:      # barometric altitude lags the road: read it that much later
            ok_e = np.isfinite(ele)     # (within the segment: not from after a pause)
            seg_end = t[np.repeat(bounds[1:] - 1, np.diff(bounds))]
            ele = np.interp(np.minimum(t + altitude_lag_s, seg_end), t[ok_e], ele[ok_e])
        lim = dict(ELEVATION_PARAMETERS, **(elevation_params or {}))['max_grade']
        z = np.full(len(t), np.nan)
        grade = np.zeros(len(t))
        keys = ('rejected_cells', 'clipped_cells', 'impossible_rise_samples')
        tot = dict.fromkeys(keys, 0)
        for a, b in zip(bounds[:-1], bounds[1:]):
            sl = slice(int(a), int(b))
            if b - a < 2 or np.isfinite(ele[sl]).sum() < 2:
                continue
            zs, diag = fuse_elevation(dist[sl], ele[sl], t_s=t[sl], params=elevation_params)
            for k in keys:
                tot[k] += diag[k]
            ds = np.diff(dist[sl])
            g = np.where(ds > 0.1, np.diff(zs) / np.where(ds > 0.1, ds, 1.0), 0.0)
            g = np.concatenate((g[:1], 0.5 * (g[:-1] + g[1:]), g[-1:]))
            grade[sl] = np.clip(np.nan_to_num(g), -lim, lim)
            z[sl] = zs
        notes['elevation'] = 'recorded'
        for k in keys:
            notes['elevation_' + k] = tot[k]
        ele = z if np.isfinite(z).any() else ele
    else:
        grade = np.zeros(len(t))
        notes['elevation'] = 'missing: flat road assumed'
    # power meter and cadence
    pw = cols['power_w']
    bad_p = np.isfinite(pw) & ((pw < 0) | (pw > MAX_POWER_W))
    notes['power_rejected'] = int(bad_p.sum())
    pw = np.where(bad_p, np.nan, pw)
    notes['power_missing'] = int((~np.isfinite(pw)).sum()) if np.isfinite(pw).any() else len(t)
    cad = cols['cadence_radps']
    cad = np.where(np.isfinite(cad) & (cad > MAX_CADENCE_RPM * RPM), np.nan, cad)
    # pauses
    segments = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b - a >= 2]
    notes['pauses'] = int(len(gaps))
    notes['paused_s'] = float(np.sum(np.diff(t)[gaps - 1])) if len(gaps) else 0.0
    heading = track_heading(cols['lat_deg'], cols['lon_deg'], dist)
    return PreparedRide(t, spd, np.arctan(grade), dist, fill_gaps(ele), pw, cad, segments, notes,
                        heading, cols['heart_rate_bpm'])


def bound_distance_steps(t_s, distance_m, speed_mps, factor=2.0):
    """Distance [m] whose steps no rider can cover replaced by the speed integral; (distance, n).

    A step of the recorded or position-derived distance longer, either way, than ``factor`` ×
    ``MAX_SPEED_MPS`` × Δt (a GPS fix at 0° latitude and back, a wheel-sensor counter glitch)
    is a bad fix, not a ride: that step becomes the trapezoid of the cleaned speed over the
    interval. ``n``: the number of steps replaced (reported as ``distance_jumps``).
    """
    dt = np.diff(t_s)
    dd = np.diff(distance_m)
    bad = ~np.isfinite(dd) | (np.abs(dd) > factor * MAX_SPEED_MPS * dt)
    if not bad.any():
        return distance_m, 0
    trap = 0.5 * (speed_mps[:-1] + speed_mps[1:]) * dt
    dd = np.where(bad, trap, dd)
    return np.concatenate(([distance_m[0]], distance_m[0] + np.cumsum(dd))), int(bad.sum())


# ----------------------------------------------------------------- evaluation


def evaluate_ride(powertrain, prep, state=None, wind=None):
    """Run ``powertrain`` over the segments; returns (outputs, summary, final state).

    The powertrain state (gear, SoC, fatigue, W′bal) carries across segments; over a pause
    the rider recovers (``powertrain.rest``). Outputs are the concatenated per-interval arrays.
    ``wind`` = (speed [m/s], direction it blows from [deg]): a steady wind whose along-track
    component (from the heading of the positions) enters the drag (2.2).
    """
    w_tail = prep.tail_wind_mps(wind)
    state = state or powertrain.initial_state()
    soc0 = state.soc
    parts, tot = [], {}
    last_end = None
    for a, b in prep.segments:
        if last_end is not None and hasattr(powertrain, 'rest'):
            state = powertrain.rest(state, float(prep.t_s[a] - prep.t_s[last_end - 1]))
        sl = slice(a, b)
        res = simulate(powertrain, prep.t_s[sl], prep.speed_mps[sl], prep.slope_rad[sl],
                       measured=prep.measured(sl), state=state,
                       wind_mps=None if w_tail is None else w_tail[sl])
        parts.append(res.outputs)
        tot = add_totals(tot, res.totals) if tot else res.totals
        state = res.state
        last_end = b
    if not parts:
        raise ValueError('no ride segment with at least 2 samples')
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    soc = lambda x: None if x is None or not np.isfinite(x) else float(x)  # noqa: E731
    s = _summary(powertrain, tot, soc(soc0), state=state)
    if 'fatigue' in out:
        s['fatigue_final'] = float(state.fatigue)
        s['fatigue_max'] = float(np.max(out['fatigue']))
        s['w_prime_balance_min_j'] = float(np.min(out['w_prime_balance_j']))
        s['w_prime_balance_final_j'] = float(state.w_prime_balance_j)
        s['exhausted_s'] = float(np.sum(out['dt_s'][out['exhausted']]))
    return out, s, state


def compare_power(t_s, dt_s, estimated_w, measured_w, window_s=30.0, min_coverage=0.8):
    """Estimated vs measured power on fixed windows: bias, RMSE, correlation [W].

    Intervals are binned by their end time into consecutive ``window_s`` windows; a window
    counts when intervals with a measured value cover at least ``min_coverage`` of it. Means
    are time-weighted. Returns a dict (None values when no window qualifies).
    """
    t = np.asarray(t_s, dtype=float)
    dt = np.asarray(dt_s, dtype=float)
    est = np.asarray(estimated_w, dtype=float)
    meas = np.asarray(measured_w, dtype=float)
    ok = np.isfinite(meas) & np.isfinite(est)
    res = dict(window_s=window_s, windows=0, bias_w=None, rmse_w=None, correlation=None,
               mean_measured_w=None, mean_estimated_w=None,
               estimated_energy_j=float(np.sum(np.where(ok, est * dt, 0.0))),
               measured_energy_j=float(np.sum(np.where(ok, meas * dt, 0.0))))
    if not ok.any():
        return res
    k = np.floor((t - t[0]) / window_s).astype(int)
    nb = int(k.max()) + 1
    cover = np.bincount(k, weights=np.where(ok, dt, 0.0), minlength=nb)
    se = np.bincount(k, weights=np.where(ok, est * dt, 0.0), minlength=nb)
    sm = np.bincount(k, weights=np.where(ok, meas * dt, 0.0), minlength=nb)
    use = cover >= min_coverage * window_s
    if not use.any():
        return res
    e, m = se[use] / cover[use], sm[use] / cover[use]
    diff = e - m
    res.update(windows=int(use.sum()), bias_w=float(np.mean(diff)),
               rmse_w=float(np.sqrt(np.mean(diff ** 2))),
               correlation=float(np.corrcoef(e, m)[0, 1]) if use.sum() > 2 and np.std(m) > 0
               and np.std(e) > 0 else None,
               mean_measured_w=float(np.mean(m)), mean_estimated_w=float(np.mean(e)))
    return res


def window_sums(t_s, dt_s, ok, series, window_s=30.0):
    """(window index per interval, covered time [s], time integrals of each of ``series``).

    Fixed windows of ``window_s`` from ``t_s[0]``; intervals where ``ok`` is False count for
    nothing (neither time nor value).
    """
    t = np.asarray(t_s, dtype=float)
    dt = np.asarray(dt_s, dtype=float)
    k = np.floor((t - t[0]) / window_s).astype(int)
    nb = int(k.max()) + 1
    cover = np.bincount(k, weights=np.where(ok, dt, 0.0), minlength=nb)
    sums = [np.bincount(k, weights=np.where(ok, np.asarray(x, dtype=float) * dt, 0.0),
                        minlength=nb) for x in series]
    return k, cover, sums


def window_cover_means(t_s, dt_s, x, window_s=30.0):
    """(covered time [s], time-weighted means) of ``x`` on fixed windows (NaN-aware).

    Windows of :func:`window_sums`; only the intervals where ``x`` is finite count.
    """
    x = np.asarray(x, dtype=float)
    _, w, (s,) = window_sums(t_s, dt_s, np.isfinite(x), (x,), window_s)
    with np.errstate(invalid='ignore', divide='ignore'):
        return w, np.where(w > 0, s / np.where(w > 0, w, 1.0), np.nan)


def window_means(t_s, dt_s, x, window_s=30.0):
    """(window end times, time-weighted means) of ``x`` on fixed windows (NaN-aware)."""
    w, mean = window_cover_means(t_s, dt_s, x, window_s)
    return float(np.asarray(t_s, dtype=float)[0]) + window_s * (np.arange(len(w)) + 1), mean


RESIDUAL_BINS = dict(
    speed_kmh=((None, 25.0), (25.0, 36.0), (36.0, None)),
    grade_pct=((None, -3.0), (-3.0, -1.0), (-1.0, 1.0), (1.0, 3.0), (3.0, None)))
HEADING_SECTORS = ('N', 'NE', 'E', 'SE', 'S', 'SW', 'W', 'NW')


def residual_breakdown(t_s, dt_s, estimated_w, measured_w, speed_mps, slope_rad,
                       heading=None, window_s=30.0, min_coverage=0.8):
    """Where the estimate misses: window residuals (estimate − meter) grouped per bin [W].

    The windows of :func:`compare_power`, grouped by their mean speed [km/h], mean grade
    [%], heading sector (8 compass sectors of the mean travel direction, when ``heading`` =
    (u_E, u_N) per interval is given: a steady wind shows as a bias that turns with the
    heading) and quarter of the ride's time. Each group: windows, bias, RMSE.
    """
    meas = np.asarray(measured_w, dtype=float)
    est = np.asarray(estimated_w, dtype=float)
    ok = np.isfinite(meas) & np.isfinite(est)
    series = [est, meas, speed_mps, np.tan(slope_rad)]
    if heading is not None:
        series += list(heading)
    _, cover, sums = window_sums(t_s, dt_s, ok, series, window_s)
    use = cover >= min_coverage * window_s
    if not use.any():
        return {}
    mean = [x[use] / cover[use] for x in sums]
    r = mean[0] - mean[1]
    groups = {}

    def stats(mask):
        return dict(windows=int(mask.sum()), bias_w=round(float(np.mean(r[mask])), 1),
                    rmse_w=round(float(np.sqrt(np.mean(r[mask] ** 2))), 1)) if mask.any() \
            else dict(windows=0, bias_w=None, rmse_w=None)
    for key, x in (('speed_kmh', mean[2] * 3.6), ('grade_pct', mean[3] * 100.0)):
        groups[key] = {f"{'' if lo is None else f'{lo:g}'}..{'' if hi is None else f'{hi:g}'}":
                       stats((x >= (-np.inf if lo is None else lo))
                             & (x < (np.inf if hi is None else hi)))
                       for lo, hi in RESIDUAL_BINS[key]}
    if heading is not None:
        bearing = np.degrees(np.arctan2(mean[4], mean[5])) % 360.0
        sector = np.floor(((bearing + 22.5) % 360.0) / 45.0).astype(int)
        groups['heading'] = {name: stats(sector == i) for i, name in enumerate(HEADING_SECTORS)}
    quarter = np.minimum((4 * np.arange(len(r)) // len(r)), 3)
    groups['time_quarter'] = {str(q + 1): stats(quarter == q) for q in range(4)}
    return groups


def _bundled(path, config_dir):
    """Whether ``path`` is a bundled config: in ``config_dir``, whether or not either is a link.

    ``colcon build --symlink-install`` installs each bundled file as a link into the build
    tree: the file's resolved folder is then not the installed ``config/`` (the bundled
    config was taken for the user's own, and the ride file's defaults were not applied).
    """
    config_dir = Path(config_dir).resolve()
    return path.absolute().parent.resolve() == config_dir or path.resolve().parent == config_dir


def config_with_fragments(config='bicycle', calibrations=(), overrides=()):
    """(base config name/path, override list, explicit keys) of config + fragments + --set.

    A YAML without ``vehicle.powertrain`` (e.g. written by ``fit ride``) is a fragment over
    the bundled ``bicycle`` config. Keys set by a non-bundled config, a fragment or ``--set``
    are explicit: the defaults read from the ride file never replace them.
    """
    from nodes.common.config import config_path, parse_override, read_parameters, share_dir
    explicit, extra = set(), []
    path = config_path(config)
    flat = read_parameters(path)
    base = config
    if 'vehicle.powertrain' not in flat:
        base = 'bicycle'
        extra += list(flat.items())
        explicit |= set(flat)
    elif not _bundled(path, share_dir() / 'config'):
        explicit |= {k for k in flat if k.startswith(('road_load.', 'vehicle.mass',
                                                      'cyclist.body_mass', 'cyclist.crit',
                                                      'cyclist.w_prime'))}
    for frag in calibrations:
        items = list(read_parameters(config_path(frag)).items())
        extra += items
        explicit |= {k for k, _ in items}
    for item in overrides:
        k, v = parse_override(item)
        extra.append((k, v))
        explicit.add(k)
    return base, extra, explicit


def evaluate_file(path, config='bicycle', overrides=(), max_gap_s=10.0, window_s=30.0,
                  estimate_only=False, calibrations=(), file_defaults=True, wind=None):
    """Evaluate a ride file; returns (summary dict, outputs, prepared ride).

    Order of precedence: ``--set`` > calibration fragments > the config file's own keys when
    it is not a bundled one > what the ride file says (bike type, rider weight, CP/W′ from the
    ride's power) > the bundled config. ``wind`` = (speed [m/s], from [deg]) of a steady wind
    (:func:`evaluate_ride`).
    """
    return evaluate_loaded(read_ride(path), config, overrides, max_gap_s, window_s,
                           estimate_only, calibrations, file_defaults, wind)


def evaluate_loaded(ride, config='bicycle', overrides=(), max_gap_s=10.0, window_s=30.0,
                    estimate_only=False, calibrations=(), file_defaults=True, wind=None):
    """:func:`evaluate_file` on a :class:`~nodes.rides.readers.Ride` already read."""
    from nodes.rides.heart import ride_heart, split_heart_keys
    base, extra, explicit = config_with_fragments(config, calibrations, overrides)
    extra, heart_values = split_heart_keys(extra)
    cfg = load_config(base, extra)
    if cfg.powertrain not in ('bicycle', 'ebike'):
        raise ValueError(f'{config}: ride needs a bicycle or ebike config, not '
                         f'{cfg.powertrain!r}')
    warnings = list(ride.warnings)
    speed_cov = max(np.isfinite(ride.speed_mps).mean(), np.isfinite(ride.distance_m).mean(),
                    np.isfinite(ride.lat_deg).mean())
    if np.isfinite(ride.distance_m).any() and np.nanmax(ride.distance_m) <= 0:
        speed_cov = min(speed_cov, np.isfinite(ride.lat_deg).mean())
    indoor = indoor_reason(ride, speed_cov)
    if indoor:              # no road: the rider model runs on the meter at standstill
        from dataclasses import replace
        zero = np.zeros(len(ride))
        ride = replace(ride, speed_mps=zero, distance_m=zero, lat_deg=zero * np.nan,
                       lon_deg=zero * np.nan)
    profile = {}
    auto = []
    if file_defaults:
        values = {k: cfg[k] for k in ('cyclist.body_mass_kg', 'road_load.frontal_area_m2')}
        over, profile = _file_defaults(ride, values)
        if cfg.powertrain == 'ebike':       # the e-bike's own mass and drag stay
            over = {k: v for k, v in over.items() if k.startswith('cyclist.')}
        auto += [(k, v) for k, v in over.items() if k not in explicit]
        if ride.has_power and not ({'cyclist.critical_power_w', 'cyclist.w_prime_j'}
                                   & explicit):
            est = critical_power_from_ride(ride.t_s, ride.power_w)
            if est is not None:
                auto += [('cyclist.critical_power_w', round(est[0], 1)),
                         ('cyclist.w_prime_j', round(est[1], 0))]
                if 'cyclist.fatigue_basis' not in explicit:   # CP/W′ are in power terms
                    auto.append(('cyclist.fatigue_basis', 'power'))
                peak = est[2].get('peak_5s_w')
                if peak and peak > cfg['cyclist.max_power_w'] and \
                        'cyclist.max_power_w' not in explicit:
                    auto.append(('cyclist.max_power_w', round(min(peak * 1.05, 2500.0), 0)))
                profile['critical_power'] = dict(source='ride mean-maximal power',
                                                 cp_w=round(est[0], 1),
                                                 w_prime_j=round(est[1], 0), **est[2])
        elif ftp_of(ride.meta) and 'cyclist.critical_power_w' not in explicit:
            ftp, src = ftp_of(ride.meta)
            auto.append(('cyclist.critical_power_w', ftp))
            profile['critical_power'] = dict(source=src, cp_w=ftp)
        profile['applied'] = dict(auto)
        cfg = load_config(base, auto + extra)
    prep = prepare_ride(ride, max_gap_s=max_gap_s,
                        altitude_lag_s=float(cfg.get('bicycle.altitude_lag_s', ALTITUDE_LAG_S)))
    if prep.notes.get('distance_jumps'):
        warnings.append(f"{prep.notes['distance_jumps']} distance step(s) faster than a rider "
                        'can go (a bad position fix or a counter reset) replaced by the speed '
                        'integral')
    cfg_solo = cfg       # the heart witness fuses with the solo rider's estimate (H4)
    if file_defaults and not indoor and cfg.powertrain == 'bicycle' \
            and 'road_load.drag_coefficient' not in explicit:
        group = _group_riding(cfg, prep)
        profile['group_riding'] = group
        if group['cda_factor'] < 1.0:
            cd = float(cfg['road_load.drag_coefficient']) * group['cda_factor']
            auto.append(('road_load.drag_coefficient', round(cd, 4)))
            profile['applied'] = dict(auto)
            cfg = load_config(base, auto + extra)
    pt = build_powertrain(cfg)
    if prep.notes.get('elevation', '').startswith('missing'):
        warnings.append('no altitude in the file: flat road assumed, climbs are not counted '
                        '(the power estimate is low on hilly rides)')
    measured_power = prep.power_w.copy()
    if estimate_only or indoor:
        prep.power_w[:] = float('nan') if estimate_only else prep.power_w
    if indoor:
        wind = None
    out, s, _ = evaluate_ride(pt, prep, wind=wind)
    out_solo = out if cfg_solo is cfg else evaluate_ride(build_powertrain(cfg_solo), prep,
                                                         wind=wind)[0]
    meas = _per_interval(prep, measured_power)
    if indoor:
        warnings.append(f'indoor/trainer session ({indoor}): no speed-based power estimate; '
                        'the rider model uses the measured power')
        cmp = compare_power(out['t_s'], out['dt_s'], np.full(len(meas), np.nan), meas, window_s)
    else:
        cmp = compare_power(out['t_s'], out['dt_s'], out['cyclist_power_estimated_w'], meas,
                            window_s)
        if cmp['windows']:
            cmp['drafting'] = _drafting(cfg, prep, out, meas, window_s, wind)
            cmp['residuals'] = residual_breakdown(
                out['t_s'], out['dt_s'], out['cyclist_power_estimated_w'], meas,
                out['speed_mps'], out['slope_rad'],
                None if prep.heading is None else tuple(
                    _per_interval_mid(prep, h) for h in prep.heading), window_s)
            cmp['energy_impossible'] = _energy_check(cfg, out, meas, window_s)
            if cmp['energy_impossible']['windows']:
                e = cmp['energy_impossible']
                warnings.append(
                    f"on {e['windows']} of {e['of']} windows the recorded climb needs more "
                    f"than the meter gave, even with no losses, at {e['mass_kg']:.0f} kg: the "
                    'altitude is wrong there, the meter reads low or rider and bike are lighter')
            d = cmp['drafting']
            if d['below_solo_fraction'] >= DRAFT_WARNING_FRACTION:
                warnings.append(
                    f"the meter reads below what a solo rider needs on {d['below_solo_min']:.0f}"
                    f" min ({100 * d['below_solo_fraction']:.0f} % of the windows): drafting "
                    'in a group or a tail wind; the speed-based estimate is high there (RMSE '
                    f"{d['solo_rmse_w']:.1f} W on the other windows)")
    s.update(ride=ride.source, config=str(config), samples=len(ride),
             start_time=_unix_time(ride.start_time), has_power_meter=ride.has_power,
             power_comparison=cmp, cleaning=prep.notes,
             indoor=indoor, warnings=warnings, file_metadata=ride.meta, rider_and_bike=profile,
             calibrations=[str(c) for c in calibrations],
             wind=None if wind is None else dict(speed_mps=float(wind[0]),
                                                 from_deg=float(wind[1])),
             cyclist_energy_j=float((out['cyclist_power_w'] * out['dt_s']).sum()),
             cyclist_energy_estimated_j=None if indoor else float(
                 (out['cyclist_power_estimated_w'] * out['dt_s']).sum()),
             elevation_gain_m=_gain(prep.elevation_m),
             oxygen_l=float((out['oxygen_uptake_lpmin'] * out['dt_s']).sum() / 60.0))
    if not indoor:              # heart rate as a second witness (nodes/rides/heart.py)
        s['heart_rate'], fused = ride_heart(cfg_solo, out_solo, meas, window_s, heart_values,
                                            _per_interval(prep, prep.heart_rate_bpm),
                                            _per_interval(prep, prep.cadence_radps),
                                            None if prep.heading is None else tuple(
                                                _per_interval(prep, h) for h in prep.heading),
                                            ride.meta)
        if fused is not None:
            out['cyclist_power_fused_w'] = fused
    out['measured_power_w'] = meas
    return s, out, prep


DRAFT_WARNING_FRACTION = 0.1     # share of below-solo windows that earns a warning


def _group_riding(cfg, prep):
    """:func:`nodes.rides.drafting.group_signature` of a prepared ride, ``cfg``'s solo rider."""
    from nodes.rides.calibrate import _samples, pedalling
    from nodes.rides import drafting
    t, v, a, slope, _, _, _ = _samples(prep)
    dt = np.diff(t, prepend=t[0]) if len(t) else t
    dt = np.where(dt > 10.0, 0.0, dt)
    cda = float(cfg['road_load.drag_coefficient']) * float(cfg['road_load.frontal_area_m2'])
    params = (cda, float(cfg['road_load.rolling_coefficient']), float(cfg['vehicle.mass_kg']),
              float(cfg['vehicle.drivetrain_efficiency']))
    g = drafting.group_signature(t, dt, v, a, slope, params, pedalling=pedalling(prep),
                                 ratio=drafting.GROUP_RATIO,
                                 rotating_mass_kg=float(cfg['vehicle.rotating_mass_kg']),
                                 rho=float(cfg['road_load.air_density_kgpm3']))
    return {k: (round(x, 3) if isinstance(x, float) else x) for k, x in g.items()}


def _drafting(cfg, prep, out, meas, window_s, wind=None):
    """:func:`nodes.rides.drafting.draft_diagnostic` of an evaluated ride."""
    from nodes.rides.drafting import draft_diagnostic, solo_floor, solo_floor_power
    cad = _per_interval(prep, prep.cadence_radps)
    cda = float(cfg['road_load.drag_coefficient']) * float(cfg['road_load.frontal_area_m2'])
    crr = float(cfg['road_load.rolling_coefficient'])
    floor = solo_floor_power(out['speed_mps'], out['accel_mps2'], out['slope_rad'],
                             float(cfg['vehicle.mass_kg']), cda, crr,
                             ~(np.isfinite(cad) & (cad <= 0)),
                             float(cfg['vehicle.rotating_mass_kg']),
                             float(cfg['road_load.air_density_kgpm3']),
                             None if wind is None else _per_interval_mid(
                                 prep, prep.tail_wind_mps(wind)))
    f_cda, f_crr = solo_floor(cda, crr)
    return draft_diagnostic(out['t_s'], out['dt_s'], out['cyclist_power_estimated_w'], meas,
                            floor, window_s, dict(cda_m2=round(f_cda, 4), crr=round(f_crr, 5)))


def _energy_check(cfg, out, meas, window_s):
    """Windows the meter cannot have powered (:func:`energy_impossible_windows`), counted."""
    from energy_models.cycling_fit import energy_impossible_windows
    _, n, of = energy_impossible_windows(
        out['t_s'], out['speed_mps'], out['accel_mps2'], out['slope_rad'], meas,
        float(cfg['vehicle.mass_kg']), window_s=window_s,
        rotating_mass_kg=float(cfg['vehicle.rotating_mass_kg']))
    return dict(windows=n, of=of, mass_kg=float(cfg['vehicle.mass_kg']))


def _per_interval(prep, x):
    return np.concatenate([x[a + 1:b] for a, b in prep.segments])


def _per_interval_mid(prep, x):
    """Midpoint value per interval of a per-sample series (as :func:`simulate` takes it)."""
    return np.concatenate([0.5 * (x[a:b - 1] + x[a + 1:b]) for a, b in prep.segments])


def _gain(z):
    z = np.asarray(z, dtype=float)
    z = z[np.isfinite(z)]
    if len(z) < 2:
        return None
    zs = moving_average(z, 15)
    return float(np.sum(np.maximum(np.diff(zs), 0.0)))


def _unix_time(value):
    """UNIX time [s] of a ride's start (a datetime, a number or None)."""
    if value is None or isinstance(value, (int, float)):
        return value
    if value.tzinfo is None:
        value = value.replace(tzinfo=_dt.timezone.utc)
    return value.timestamp()
