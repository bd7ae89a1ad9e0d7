"""The sequential part of the hybrid EMS as one kernel on plain numbers (optionally compiled).

:func:`ems_loop` is the loop of :func:`energy_models.ems.run_ems` over intervals: ζ law,
SoC window, start cost, stop hysteresis, minimum on/off times, argmin of H = P_f + ζ P_b
(2.54) over the candidates and the SoC recursion (2.41). It only indexes sequences and does
float arithmetic, so one definition runs two ways:

- compiled by Numba (``numba.njit``, cached on disk) on numpy arrays, when Numba is
  installed: about 0.1 µs per interval;
- as plain Python on lists (``.tolist()`` of the same arrays), the fall-back without Numba
  or with ``VEHICLE_ENERGY_NUMBA=0`` in the environment: a few µs per interval.

Both give the same numbers (tested). Numba is imported on the first hybrid run only
(:func:`kernel`), so nothing else pays its import time.

The battery relations it calls (V_b0/R_b tables, current (2.39)/(2.40), terminal power) are
those of :mod:`energy_models.battery_kernel`, the functions every other path uses too.
"""
import math
import warnings

import numpy as np

from . import jit
from .battery_kernel import interp, MODELS as BATTERY_MODELS, soc_current, \
    soc_terminal_power  # noqa: F401 - interp and BATTERY_MODELS: re-exported

# indices of the float parameter vector of ems_loop
(P_SOC_MIN, P_SOC_MAX, P_Q_C, P_START_J, P_HORIZON, P_MIN_ON, P_MIN_OFF, P_STOP_J, P_PEN_A,
 P_ZMIN, P_ZMAX, P_KP, P_KI, P_PERIOD, P_KD, P_REF0, P_KIN, P_BLEND_START, P_BLEND_DIST,
 P_ZINIT, P_EFF) = range(21)
# indices of the flag vector
(F_ADAPTIVE, F_DISC, F_PI, F_BLENDED, F_TRAC, F_OFFS, F_MEAS, F_MODEL) = range(8)
# indices of the state vector (in and out)
(S_SOC, S_Z, S_BASE, S_PREV, S_INTEG, S_SINCE, S_ENG, S_T_ON, S_T_OFF, S_STARTS,
 S_DIST) = range(11)


# the battery relations are those of energy_models.battery_kernel (written once)
battery_current = soc_current
battery_terminal_power = soc_terminal_power


def ems_loop(pf, pb, pl, ds_lo, ds_hi, dts, vs, forced, on_ok, same, trac, offs, meas_pl,
             meas_on, par, flags, ocv_x, ocv_y, r_x, r_y, st, choice, soc_start, soc_end,
             zeta_out, ref_out, start_out, cap_out):
    """The EMS loop over n intervals × K candidates (column 0 engine off).

    pf, pb, pl: rows of P_f (+inf infeasible), P_b (nominal), P_l per candidate; ds_lo/ds_hi:
    1.2 × the smallest/largest nominal ΔSoC of each row; ``same``: rows whose engine-on
    candidates are all equal; on_ok: rows with a feasible engine-on candidate; par, flags:
    parameter and flag vectors (indices ``P_*``, ``F_*``); st: state vector (``S_*``),
    updated in place; the last seven arguments are the per-interval outputs, filled in.
    """
    inf = math.inf
    soc_min, soc_max, q_c = par[P_SOC_MIN], par[P_SOC_MAX], par[P_Q_C]
    start_j, horizon, stop_j = par[P_START_J], par[P_HORIZON], par[P_STOP_J]
    min_on, min_off, pen_a = par[P_MIN_ON], par[P_MIN_OFF], par[P_PEN_A]
    zmin, zmax, kp, ki = par[P_ZMIN], par[P_ZMAX], par[P_KP], par[P_KI]
    period, kd, kin = par[P_PERIOD], par[P_KD], par[P_KIN]
    adaptive, use_disc, use_pi = flags[F_ADAPTIVE], flags[F_DISC], flags[F_PI]
    blended, use_trac, use_offs, use_meas = (flags[F_BLENDED], flags[F_TRAC], flags[F_OFFS],
                                             flags[F_MEAS])
    model, eff = flags[F_MODEL], par[P_EFF]
    ref0 = par[P_REF0]
    soc, z, base, prev, integ, since = (st[S_SOC], st[S_Z], st[S_BASE], st[S_PREV],
                                        st[S_INTEG], st[S_SINCE])
    eng = st[S_ENG] > 0.5
    t_on, t_off, starts, dist = st[S_T_ON], st[S_T_OFF], st[S_STARTS], st[S_DIST]
    n = len(dts)
    for k in range(n):
        dt = dts[k]
        row_f, row_b, row_l = pf[k], pb[k], pl[k]
        n_c = len(row_f)
        if blended:             # ems.soc_reference(), inlined
            x = dist / par[P_BLEND_DIST]
            x = 1.0 if 1.0 < x else x           # min(x, 1.0)
            ref0 = par[P_BLEND_START] + (par[P_REF0] - par[P_BLEND_START]) * x
        ref = ref0 + kin * offs[k] if use_offs else ref0
        if adaptive:            # ems.zeta_update(), inlined
            e = ref - soc
            if use_disc:
                since += dt
                if since >= period:
                    since -= period
                    new = 0.5 * (base + prev) + kd * e
                    prev, base = base, min(max(new, zmin), zmax)
                z = base
            if use_pi:
                trial = integ + e * dt
                raw = base + kp * e + ki * trial
                if not ((raw > zmax and e > 0) or (raw < zmin and e < 0)):
                    integ = trial
                z = base + kp * e + ki * integ
                z = zmin if z < zmin else (zmax if z > zmax else z)
        if pen_a:               # ems.soc_penalty(), inlined
            xp = (soc - ref) / (0.5 * (soc_max - soc_min))
            zh = z * (1.0 - xp ** pen_a)
        else:
            zh = z
        j = -1
        near = False            # close to a bound: exact ΔSoC of every candidate
        h_off = h_on = inf
        jo = 0
        if use_meas and meas_pl[k] == meas_pl[k]:      # measured operating point
            j = 1 if meas_on[k] else 0
            cap_out[k] = meas_pl[k]
        elif soc + ds_lo[k] < soc_min or soc + ds_hi[k] > soc_max:
            near = True
            n_out = 0
            for c in range(n_c):
                s1 = soc - battery_current(row_l[c], soc, model, eff, ocv_x, ocv_y, r_x,
                                           r_y) * dt / q_c
                if s1 < soc_min or s1 > soc_max:
                    n_out += 1
            if n_out == n_c:    # nothing keeps SoC inside: take the one moving it inward
                must_on = forced[k] or (eng and t_on < min_on)
                any_on = False
                for c in range(1, n_c):
                    if row_f[c] < inf:
                        any_on = True
                skip0 = must_on and any_on                  # the engine must (keep) run(ning)
                any_feas = any_on or (row_f[0] < inf and not skip0)
                ds_min = inf
                for c in range(n_c):
                    if not any_feas or (row_f[c] < inf and not (c == 0 and skip0)):
                        d = -battery_current(row_l[c], soc, model, eff, ocv_x, ocv_y, r_x,
                                             r_y) * dt / q_c
                        if d < ds_min:
                            ds_min = d
                best = 0.0
                for c in range(n_c):
                    if not any_feas or (row_f[c] < inf and not (c == 0 and skip0)):
                        d = -battery_current(row_l[c], soc, model, eff, ocv_x, ocv_y, r_x,
                                             r_y) * dt / q_c
                        if j < 0 or (d < best if soc + ds_min > soc_max else d > best):
                            j, best = c, d
            else:
                for c in range(n_c):
                    s1 = soc - battery_current(row_l[c], soc, model, eff, ocv_x, ocv_y,
                                               r_x, r_y) * dt / q_c
                    h = inf if (s1 < soc_min or s1 > soc_max) else row_f[c] + zh * row_b[c]
                    if c == 0:
                        h_off = h
                    elif c == 1 or h < h_on:
                        h_on, jo = h, c - 1
        elif same[k]:
            h_off = row_f[0] + zh * row_b[0]
            h_on = row_f[1] + zh * row_b[1]
        else:
            h_off = row_f[0] + zh * row_b[0]
            h_on = row_f[1] + zh * row_b[1]
            for c in range(2, n_c):
                h = row_f[c] + zh * row_b[c]
                if h < h_on:
                    h_on, jo = h, c - 1
        if j < 0:
            if not eng and start_j:
                h_on += start_j / (dt if dt > horizon else horizon)
            elif use_trac and eng and trac[k]:      # stop hysteresis while driving
                h_off += stop_j / (dt if dt > horizon else horizon)
            allow_off = h_off < inf and not forced[k]
            allow_on = on_ok[k] and h_on < inf
            if eng and t_on < min_on and allow_on:
                allow_off = False
            if not eng and t_off < min_off and allow_off:
                allow_on = False
            if allow_on and (not allow_off or h_on < h_off):
                j = jo + 1
            elif allow_off:
                j = 0
            else:               # nothing feasible: most capable candidate (clipped later)
                j = jo + 1 if on_ok[k] or h_off == inf else 0
        if near:
            dsj = -battery_current(row_l[j], soc, model, eff, ocv_x, ocv_y, r_x,
                                   r_y) * dt / q_c
            if soc + dsj < soc_min or soc + dsj > soc_max:
                # the candidate taken leaves the window: the battery delivers only what keeps
                # SoC on the bound, the rest is reported (battery_deficit_w)
                edge = soc_max if soc + dsj > soc_max else soc_min
                i_cap = (soc - edge) * q_c / dt
                i_cap = max(i_cap, 0.0) if edge == soc_min else min(i_cap, 0.0)
                cap_out[k] = battery_terminal_power(i_cap, soc, model, eff, ocv_x, ocv_y,
                                                    r_x, r_y)
        if j > 0:
            if not eng:
                starts += 1
                start_out[k] = True
                t_on = 0.0
            t_on += dt
            eng = True
        else:
            if eng:
                t_off = 0.0
            t_off += dt
            eng = False
        choice[k] = j
        soc_start[k] = soc
        cap = cap_out[k]
        p_used = row_l[j] if cap != cap else cap
        soc -= battery_current(p_used, soc, model, eff, ocv_x, ocv_y, r_x, r_y) * dt / q_c
        soc_end[k] = soc
        zeta_out[k] = z
        ref_out[k] = ref
        dist += vs[k] * dt
    st[S_SOC], st[S_Z], st[S_BASE], st[S_PREV], st[S_INTEG], st[S_SINCE] = (
        soc, z, base, prev, integ, since)
    st[S_ENG] = 1.0 if eng else 0.0
    st[S_T_ON], st[S_T_OFF], st[S_STARTS], st[S_DIST] = t_on, t_off, starts, dist


jit.jitable(ems_loop)       # callable from ems_one's compiled code
# per-interval inputs of ems_one (a float vector) and its outputs (res)
(I_DT, I_V, I_FORCED, I_TRAC, I_OFFS, I_MEAS, I_MEAS_ON) = range(7)
(O_CHOICE, O_SOC_START, O_SOC, O_ZETA, O_REF, O_START, O_CAP) = range(7)


def ems_one(pf, pb, pl, ds, iv, par, flags, ocv_x, ocv_y, r_x, r_y, st, res):
    """:func:`ems_loop` on one interval: rows of K candidates, the interval's inputs ``iv``.

    ``pf``/``pb``/``pl``/``ds``: the interval's rows of P_f (+inf infeasible), nominal P_b,
    P_l and nominal ΔSoC; ``iv``: float vector (indices ``I_*``; flags as 0/1); the row
    minima and the feasibility of the engine-on candidates are taken here. ``st`` is
    updated in place, ``res`` (indices ``O_*``) receives the seven outputs of the loop.
    For the online step: one compiled call with few arguments instead of the loop's 28.
    """
    n_c = len(pf)
    on_ok = False
    for c in range(1, n_c):
        if pf[c] < math.inf:
            on_ok = True
    lo = hi = ds[0]
    for c in range(1, n_c):
        lo = ds[c] if ds[c] < lo else lo
        hi = ds[c] if ds[c] > hi else hi
    fl = np.zeros(6)
    fl[0], fl[1], fl[2], fl[3] = 1.2 * lo, 1.2 * hi, iv[I_DT], iv[I_V]
    fl[4], fl[5] = iv[I_OFFS], iv[I_MEAS]
    bo = np.zeros(5, dtype=np.bool_)
    bo[0], bo[1], bo[2], bo[3] = iv[I_FORCED] > 0.5, on_ok, iv[I_TRAC] > 0.5, \
        iv[I_MEAS_ON] > 0.5
    choice = np.zeros(1, dtype=np.int64)
    outs = np.zeros(4)
    start = np.zeros(1, dtype=np.bool_)
    cap = np.full(1, math.nan)
    ems_loop(pf.reshape((1, n_c)), pb.reshape((1, n_c)), pl.reshape((1, n_c)), fl[0:1],
             fl[1:2], fl[2:3], fl[3:4], bo[0:1], bo[1:2], bo[4:5], bo[2:3], fl[4:5], fl[5:6],
             bo[3:4], par, flags, ocv_x, ocv_y, r_x, r_y, st, choice, outs[0:1], outs[1:2],
             outs[2:3], outs[3:4], start, cap)
    res[O_CHOICE] = choice[0]
    res[O_SOC_START], res[O_SOC], res[O_ZETA], res[O_REF] = outs[0], outs[1], outs[2], outs[3]
    res[O_START] = 1.0 if start[0] else 0.0
    res[O_CAP] = cap[0]


jit.jitable(ems_one)        # callable from the fused hybrid steps (energy_models.hybrid_kernel)


_COMPILED = {}


def compiled():
    """The Numba-compiled :func:`ems_loop`, or None (no Numba, or VEHICLE_ENERGY_NUMBA=0).

    Compiles on the first call (cached on disk in the user cache directory of
    :func:`energy_models.jit.cache_dir` when it is writable).
    """
    if 'loop' not in _COMPILED:
        _COMPILED['loop'] = jit.njit(ems_loop)
    return _COMPILED['loop']


def compiled_one():
    """The Numba-compiled :func:`ems_one`, or None (no Numba, or the loop not compiled)."""
    if compiled() is None:
        return None
    if 'one' not in _COMPILED:
        _COMPILED['one'] = jit.njit(ems_one)
    return _COMPILED['one']


def warm_up():
    """Compile (or load from the disk cache) the kernel now; True when it is compiled.

    The hybrid powertrains call this when built, so a live node pays the one-time cost
    (Numba's import and the cache load, or a first compile) at start-up, not on its first
    sample. A Numba that fails to compile the kernel is reported once and the Python loop
    is used instead.
    """
    fn = compiled()
    if fn is None or _COMPILED.get('warm'):
        return fn is not None
    _COMPILED['warm'] = True
    z = np.zeros(1)
    b = np.zeros(1, dtype=bool)
    rows = (np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), z, z, np.ones(1), z, b, b,
            b, b, z, z, b, np.zeros(21), np.zeros(8, dtype=np.int64), z, np.ones(1), z, z)
    st = np.array([0.5, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1e9, 0.0, 0.0])
    outs = (np.zeros(1, dtype=np.int64), z.copy(), z.copy(), z.copy(), z.copy(), b.copy(),
            np.full(1, math.nan))
    try:
        rows[14][P_Q_C] = rows[14][P_SOC_MAX] = 1.0
        fn(*rows, st, *outs)
    except Exception as exc:    # noqa: BLE001 - any Numba failure: the Python loop runs
        warnings.warn(f'Numba could not compile the EMS loop ({exc!r}); using the Python '
                      'loop', RuntimeWarning, stacklevel=2)
        _COMPILED['loop'] = None
        return False
    try:
        compiled_one()(*(np.zeros(2),) * 3, np.ones(2), np.zeros(7), *rows[14:], st,
                       np.zeros(7))
    except Exception as exc:    # noqa: BLE001 - the one-interval call then takes the loop
        warnings.warn(f'Numba could not compile the one-interval EMS ({exc!r}); using the '
                      'loop', RuntimeWarning, stacklevel=2)
        _COMPILED['one'] = None
    return True


def kernel(use_numba=None):
    """(loop function, whether it wants numpy arrays): compiled when available.

    ``use_numba``: None = automatic, False = the Python loop (on lists), True = compiled
    (None is returned as the function when Numba is not available).
    """
    if use_numba is False:
        return ems_loop, False
    warm_up()
    fn = compiled()
    if fn is None:
        return (None, True) if use_numba else (ems_loop, False)
    return fn, True
