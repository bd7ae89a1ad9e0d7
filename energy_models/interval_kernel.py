"""How a powertrain calls its one-interval kernel (ICEV, BEV, bicycle and e-bike).

A kernel module (:mod:`energy_models.icev_kernel`, :mod:`energy_models.bev_kernel`,
:mod:`energy_models.ebike_kernel`) names the slots of its configuration vector (``C_*``), the
size of its interval, output and state vectors (``N_INTERVAL``, ``N_OUT``, ``N_STATE``: 0
when the only carried value, gear or SoC, is the interval vector's last slot), its output
names (``OUTPUTS``), which outputs are flags and integers (``FLAGS``, ``INTS``) and its
kernels (``KERNELS``: the one-interval step, then the batch loop over it if it has one,
each compiled by ``compiled(name)``). This module is the glue the powertrains share:

- :func:`road_config`: the road-load and drive slots of the configuration vector;
- :func:`select_kernel`: which kernel runs an interval or a batch (or the element-wise
  chain);
- :func:`call_interval`: one interval through the compiled step (preallocated vectors) or
  the same function in Python (lists), the outputs as a dict;
- :func:`call_rows`: the batch through the compiled loop, the outputs as a dict of arrays;
- :func:`load_interval` / :func:`store_column`: the batch loop's interval vector and output
  columns (compiled with the loop);
- :class:`Layout`: the output vector of a powertrain that publishes a subset of its
  kernel's outputs in its own order (the bicycle, the e-bike);
- :func:`pack_arrays` / :func:`part`: an online kernel's arrays in two blocks for its
  ``*_packed`` wrapper (every kernel module here and :mod:`energy_models.hybrid_kernel`: one
  compiled call with two arrays instead of 9-23).
"""
import numpy as np

from . import jit
from .jit import fast


def road_config(cf, k, road, wheel_radius_m, efficiency):
    """Write the road-load (2.1)-(2.3) and drive slots of kernel module ``k`` into ``cf``."""
    cf[k.C_MT], cf[k.C_C0], cf[k.C_C1] = road.inertial_mass_kg, road.c0_n, road.c1_nspm
    cf[k.C_C2], cf[k.C_M], cf[k.C_WIND] = road.c2_ns2pm2, road.mass_kg, road.wind_mps
    cf[k.C_CCR], cf[k.C_G] = road.cornering_coefficient, road.g
    cf[k.C_RW], cf[k.C_ETA] = wheel_radius_m, efficiency


class Layout:
    """The vectors of kernel module ``k`` as a powertrain publishes them (for the calls here).

    ``outputs``: the published names in their order, ``flags`` and ``ints``: their positions
    in ``outputs``; ``n_out``: the length of the output vector the kernel writes (positions
    past ``outputs`` take what is not published). Has the attributes of a kernel module
    that :func:`call_interval` and :func:`call_rows` read.
    """

    def __init__(self, k, outputs, flags, ints, n_out):
        self.N_INTERVAL, self.N_STATE, self.N_OUT = k.N_INTERVAL, k.N_STATE, n_out
        self.OUTPUTS, self.FLAGS, self.INTS = tuple(outputs), tuple(flags), tuple(ints)


def select_kernel(owner, k, iv, state, state_cls, applies=True):
    """The kernel of module ``k`` for ``iv`` as (function, compiled), or None.

    None (the element-wise chain runs) for measured inputs, a wind or curvature profile,
    ``owner.fused`` false, a state not exactly of class ``state_cls`` or ``applies`` false
    (a configuration the kernel does not cover). One interval (floats): the step
    ``k.KERNELS[0]``, compiled when Numba is available, else the same function in Python.
    Arrays: the compiled batch loop ``k.KERNELS[1]``, else None (without Numba the
    element-wise chain on numpy arrays does the batch; so it does for a kernel without a
    loop, and for no interval).
    """
    if iv.measured or not owner.fused or state.__class__ is not state_cls \
            or iv.wind_mps is not None or iv.curvature_1pm is not None or not applies:
        return None
    names = k.KERNELS
    if iv.speed_mps.__class__ is float:
        fn = k.compiled(names[0])
        return (fn, True) if fn is not None else (getattr(k, names[0]), False)
    fn = k.compiled(names[1]) if len(names) > 1 and len(iv) else None
    return (fn, True) if fn is not None else None


def call_interval(owner, fn, compiled, k, iv, last, args, args_l, vec=None):
    """One interval (t, Δt, v, a, slope, ``last``) by kernel ``fn`` of module (or layout) ``k``.

    ``compiled``: ``fn`` is the Numba function, called on ``owner``'s preallocated vectors
    with ``args`` (arrays); else it is the Python function, called on lists with ``args_l``.
    ``last``: the carried value the kernel takes (gear, SoC). ``vec``: for a kernel with a
    state vector (``k.N_STATE`` > 0, passed between the arguments and the outputs and
    updated in place), its values before the interval as a list; compiled, None when
    ``owner``'s buffer holds them already (the vector the previous call left). Returns
    (outputs dict with flags as bool and integer outputs as int, the kernel's return value,
    the state vector after as a list, or None without one).
    """
    if compiled:
        b = owner.__dict__.get('_buffers')
        if b is None:
            b = owner._buffers = (np.zeros(k.N_INTERVAL), np.zeros(k.N_OUT),
                                  np.zeros(k.N_STATE))
        ivec, res, st = b
        ivec[0], ivec[1], ivec[2], ivec[3], ivec[4], ivec[5] = (
            iv.t_s, iv.dt_s, iv.speed_mps, iv.accel_mps2, iv.slope_rad, last)
        if k.N_STATE:
            if vec is not None:
                st[:] = vec
            ret = fast(fn)(ivec, *args, st, res)
            vec = st.tolist()
        else:
            ret = fast(fn)(ivec, *args, res)
        vals = res.tolist()
    else:
        vals = [0.0] * k.N_OUT
        ivl = [iv.t_s, iv.dt_s, iv.speed_mps, iv.accel_mps2, iv.slope_rad, last]
        ret = fn(ivl, *args_l, vec, vals) if k.N_STATE else fn(ivl, *args_l, vals)
    for j in k.FLAGS:
        vals[j] = vals[j] > 0.5
    for j in k.INTS:
        vals[j] = int(vals[j])
    return dict(zip(k.OUTPUTS, vals)), ret, vec


def call_rows(fn, k, iv, last, args, *after):
    """The batch's intervals by the compiled loop ``fn`` of module (or layout) ``k``.

    ``fn(t, Δt, v, a, slope, last, *args, *after, out)`` fills ``out`` (``k.N_OUT`` × n, an
    interval a column); ``after``: the state vector of a kernel with one (updated in place).
    Returns (outputs dict of arrays: flags as bool, integer outputs as int64, the source
    codes ``*_source`` as int8 like the element-wise chain's; the loop's return value).
    """
    n = len(iv)
    cols = [np.ascontiguousarray(np.broadcast_to(x, (n,)), dtype=float) for x in (
        iv.t_s, iv.dt_s, iv.speed_mps, iv.accel_mps2, iv.slope_rad)]
    out = np.empty((k.N_OUT, n))
    ret = fn(*cols, last, *args, *after, out)
    names = k.OUTPUTS
    res = dict(zip(names, out))
    for j in k.FLAGS:
        res[names[j]] = out[j] > 0.5
    for j in k.INTS:
        res[names[j]] = out[j].astype(np.int8 if names[j].endswith('_source') else np.int64)
    return res, ret


@jit.jitable
def load_interval(ivec, j, t, dt, v, a, alpha, last):
    """The interval vector (t, Δt, v, a, slope, ``last``) of the batch's interval ``j``."""
    ivec[0], ivec[1], ivec[2], ivec[3], ivec[4], ivec[5] = t[j], dt[j], v[j], a[j], alpha[j], \
        last


@jit.jitable
def store_column(res, out, j):
    """The output vector ``res`` of one interval into column ``j`` of ``out``."""
    for i in range(len(res)):
        out[i, j] = res[i]


# -- the online step on preallocated vectors (energy_models.step_vectors)

@jit.jitable
def midpoint_interval(ivec, t0, v0, a0, t1, v1, a1, j_t, j_dt, j_v, j_a, j_alpha):
    """The interval one online sample closes into ``ivec`` (slots ``j_*``; -1: not stored).

    The arithmetic of :func:`energy_models.profile.one_interval`: Δt = t₁ − t₀, midpoint
    speed and slope, a = (v₁ − v₀)/Δt. Returns (Δt, v, a, slope).
    """
    dt = t1 - t0
    v = 0.5 * (v0 + v1)
    a = (v1 - v0) / dt
    alpha = 0.5 * (a0 + a1)
    if j_t >= 0:
        ivec[j_t] = t1
    ivec[j_dt], ivec[j_v], ivec[j_a], ivec[j_alpha] = dt, v, a, alpha
    return dt, v, a, alpha


@jit.jitable
def gather_outputs(out, src, res, t1, dt, v, a, alpha):
    """A published output vector from a kernel's result: the interval, then ``res[src[i]]``.

    ``out[0:5]`` = (t, Δt, v, a, slope); ``out[i]`` = ``res[src[i]]`` for i ≥ 5, 0.0 where
    ``src[i]`` < 0 (the outputs a powertrain fixes, e.g. the estimated-source codes).
    """
    out[0], out[1], out[2], out[3], out[4] = t1, dt, v, a, alpha
    for i in range(5, len(src)):
        j = src[i]
        out[i] = res[j] if j >= 0 else 0.0


@jit.jitable
def _add_total(tot, present, i, x):
    """Total ``i`` plus ``x`` (``x`` itself while the total does not exist yet)."""
    if present[i] > 0.5:
        tot[i] = tot[i] + x
    else:
        tot[i] = x
        present[i] = 1.0


@jit.jitable
def accumulate_totals(out, plan, tot, present):
    """One interval's output vector ``out`` added into the running totals ``tot``.

    :func:`energy_models.summary.accumulate_one` on vectors, the same additions in the same
    order (bit for bit): ``plan`` (int64, :func:`energy_models.summary.totals_plan`) holds the
    output positions of Δt, speed and wheel power, then each energy total (slot, its powers),
    counted flag (slot, output) and extremum (minimum and maximum slot, output); the slots
    0-4 are duration, distance, intervals, traction and braking energy. ``present``: 1.0
    where a total exists (0.0: it takes this interval's value).
    """
    dt = out[plan[0]]
    wp = out[plan[2]] * dt
    _add_total(tot, present, 0, dt)
    _add_total(tot, present, 1, out[plan[1]] * dt)
    _add_total(tot, present, 2, 1.0)
    _add_total(tot, present, 3, wp if wp > 0 else 0.0)
    _add_total(tot, present, 4, wp if wp < 0 else 0.0)
    k = 4
    for _ in range(plan[3]):
        slot, n = plan[k], plan[k + 1]
        x = 0.0
        for m in range(n):
            x = x + out[plan[k + 2 + m]] * dt
        _add_total(tot, present, slot, x)
        k += 2 + n
    n_flags = plan[k]
    k += 1
    for _ in range(n_flags):
        _add_total(tot, present, plan[k], 1.0 if out[plan[k + 1]] > 0.5 else 0.0)
        k += 2
    n_ext = plan[k]
    k += 1
    for _ in range(n_ext):
        lo, hi, x = plan[k], plan[k + 1], out[plan[k + 2]]
        if present[lo] > 0.5:
            tot[lo] = x if x < tot[lo] else tot[lo]
        else:
            tot[lo], present[lo] = x, 1.0
        if present[hi] > 0.5:
            tot[hi] = x if x > tot[hi] else tot[hi]
        else:
            tot[hi], present[hi] = x, 1.0
        k += 3


# -- the online kernels' arrays packed into two blocks (energy_models.step_vectors)
#
# A compiled call types and unboxes each array argument (an array object, its data and a
# reference for the call, touched per call): cold (the caches emptied between samples, as at
# 100 Hz on a shared host), about 0.7 µs per array over a floor of about 19 µs per call. The
# online kernels take 9-23 arrays; their ``*_packed`` wrappers take the same arrays as two
# blocks, one float64 and one int64, and slice them apart (views, no copy) for the call.

def pack_arrays(arrays):
    """(float64 block, int64 block, layout, views) of the 1-D ``arrays`` packed for a call.

    The int64 block starts with the (start, stop) of every array in its block, two per
    array in order (:func:`part` slices them apart); ``layout``: one letter per array, ``f``
    float64 or ``i`` int64; ``views``: each array's view into its block (the values copied).
    None when an array is not a 1-D float64 or int64 array.
    """
    kinds = []
    for a in arrays:
        if a.ndim != 1 or a.dtype not in (np.float64, np.int64):
            return None
        kinds.append('i' if a.dtype == np.int64 else 'f')
    sizes = {'f': 0, 'i': 2 * len(arrays)}
    bounds = []
    for a, kind in zip(arrays, kinds):
        bounds += [sizes[kind], sizes[kind] + len(a)]
        sizes[kind] += len(a)
    f = np.zeros(max(sizes['f'], 1))
    n = np.zeros(sizes['i'], dtype=np.int64)
    n[:2 * len(arrays)] = bounds
    views = []
    for j, (a, kind) in enumerate(zip(arrays, kinds)):
        v = (n if kind == 'i' else f)[bounds[2 * j]:bounds[2 * j + 1]]
        v[:] = a
        views.append(v)
    return f, n, ''.join(kinds), views


@jit.jitable
def part(block, n, j):
    """Array ``j`` of a :func:`pack_arrays` call: its view into ``block`` (``f`` or ``n``)."""
    return block[n[2 * j]:n[2 * j + 1]]
