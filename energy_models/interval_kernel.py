"""How a powertrain calls its one-interval kernel (ICEV, BEV; the e-bike's carries a state).

A kernel module (:mod:`energy_models.icev_kernel`, :mod:`energy_models.bev_kernel`, ...)
names the slots of its configuration vector (``C_*``), the size of its interval and output
vectors (``N_INTERVAL``, ``N_OUT``), its output names (``OUTPUTS``) and which outputs are
flags and integers (``FLAGS``, ``INTS``). These two functions are the glue the powertrains
share: the road-load and drive slots of the configuration, and one interval through the
compiled kernel (preallocated vectors) or the same function in Python (lists).
"""
import numpy as np

from .jit import fast


def road_config(cf, k, road, wheel_radius_m, efficiency):
    """Write the road-load (2.1)-(2.3) and drive slots of kernel module ``k`` into ``cf``."""
    cf[k.C_MT], cf[k.C_C0], cf[k.C_C1] = road.inertial_mass_kg, road.c0_n, road.c1_nspm
    cf[k.C_C2], cf[k.C_M], cf[k.C_WIND] = road.c2_ns2pm2, road.mass_kg, road.wind_mps
    cf[k.C_CCR], cf[k.C_G] = road.cornering_coefficient, road.g
    cf[k.C_RW], cf[k.C_ETA] = wheel_radius_m, efficiency


def call_interval(owner, fn, compiled, k, iv, last, args, args_l):
    """One interval (t, Δt, v, a, slope, ``last``) by kernel ``fn`` of module ``k``.

    ``compiled``: ``fn`` is the Numba function, called on ``owner``'s preallocated vectors
    with ``args`` (arrays); else it is the Python function, called on lists with ``args_l``.
    ``last``: the carried value the kernel takes (gear, SoC). Returns (outputs dict with
    flags as bool and integer outputs as int, the kernel's return value).
    """
    if compiled:
        b = owner.__dict__.get('_buffers')
        if b is None:
            b = owner._buffers = (np.zeros(k.N_INTERVAL), np.zeros(k.N_OUT))
        ivec, res = b
        ivec[0], ivec[1], ivec[2], ivec[3], ivec[4], ivec[5] = (
            iv.t_s, iv.dt_s, iv.speed_mps, iv.accel_mps2, iv.slope_rad, last)
        ret = fast(fn)(ivec, *args, res)
        vals = res.tolist()
    else:
        vals = [0.0] * k.N_OUT
        ret = fn([iv.t_s, iv.dt_s, iv.speed_mps, iv.accel_mps2, iv.slope_rad, last],
                 *args_l, vals)
    for j in k.FLAGS:
        vals[j] = vals[j] > 0.5
    for j in k.INTS:
        vals[j] = int(vals[j])
    return dict(zip(k.OUTPUTS, vals)), ret
