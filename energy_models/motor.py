"""Electric machine: quadratic loss model, torque limits, generator quadrant, power link.

Equations (2.31)-(2.38), (2.45). Units: N·m, rad/s, W, J. P_m > 0 when motoring.
Coefficient units (2.36): k_m0 [W], k_m1 [W·s/rad], k_m2 [W·s²/rad²], k_m3 [-],
k_m4 [W/(N·m)²], k_m5 [W·s/(rad·(N·m)²)], k_m6 [W·s²/(rad²·(N·m)²)], k_m7 [N·m].
"""
from dataclasses import dataclass

import numpy as np

from .drivetrain import machine_torque
from .elementwise import as_values, ops
from .jit import jitable
from .params import ConfigError, FLOAT, FLOAT_LIST, Param, REQUIRED

_EM = ('bev', 'hev_parallel', 'hev_series', 'ebike')

PARAMETERS = (
    Param('motor.k_m0', FLOAT, 0.0, 'W', 0.0, 20000.0,
          'quadratic model (2.36): constant loss k_m0 (inverter, while the machine runs)'),
    Param('motor.k_m1', FLOAT, 0.0, 'W*s/rad', 0.0, 50.0,
          'quadratic model (2.36): speed loss k_m1 ω (friction)'),
    Param('motor.k_m2', FLOAT, 0.0, 'W*s^2/rad^2', 0.0, 1.0,
          'quadratic model (2.36): speed loss k_m2 ω² (iron, windage)'),
    Param('motor.k_m3', FLOAT, 1.0, '-', 0.5, 1.5,
          'quadratic model (2.36): mechanical power factor k_m3 (1 for a loss-free machine)'),
    Param('motor.k_m4', FLOAT, 0.0, 'W/(N*m)^2', 0.0, 10.0,
          'quadratic model (2.36): copper loss k_m4 T²'),
    Param('motor.k_m5', FLOAT, 0.0, 'W*s/(rad*(N*m)^2)', -0.1, 0.1,
          'quadratic model (2.36): k_m5 ω T²'),
    Param('motor.k_m6', FLOAT, 0.0, 'W*s^2/(rad^2*(N*m)^2)', -1e-3, 1e-3,
          'quadratic model (2.36): k_m6 ω² T²'),
    Param('motor.partial_k', FLOAT_LIST, [], '-', -1e4, 2e4,
          'coefficients k_m0..k_m6 (units of (2.36)) of a multi-machine drive with only its '
          'primary machine energised (the others unexcited, coasting); empty = one mode '
          '(2.36b)', min_len=0, max_len=7),
    Param('motor.partial_torque_fraction', FLOAT, 1.0, '-', 0.01, 1.0,
          'share of T_m,max(ω) the primary machine delivers alone (partial mode of (2.36b))'),
    Param('motor.k_m7', FLOAT, REQUIRED, 'N*m', 1.0, 10000.0,
          'peak torque k_m7 of (2.37), available from standstill to the base speed',
          required_for=_EM, fallback=10000.0),
    Param('motor.base_speed_radps', FLOAT, REQUIRED, 'rad/s', 1.0, 3000.0,
          'base speed ω_m,base of (2.37): constant torque below, constant power above',
          required_for=_EM, fallback=3000.0),
    Param('motor.max_speed_radps', FLOAT, 1100.0, 'rad/s', 10.0, 5000.0,
          'maximum machine speed ω_m,max'),
    Param('motor.gear_ratio', FLOAT, REQUIRED, '-', 0.5, 40.0,
          'overall reduction γ_m from machine to wheel (2.31)', required_for=_EM, fallback=1.0),
    Param('motor.regen_fraction', FLOAT, 1.0, '-', 0.0, 1.0,
          'k_b of (2.14): share of braking requested from the machine (rest: friction brakes)',
          runtime=True),
    Param('motor.regen_min_speed_mps', FLOAT, 0.0, 'm/s', 0.0, 10.0,
          'below this speed braking is all friction (regeneration fades out)', runtime=True),
    Param('electrical.aux_power_w', FLOAT, 0.0, 'W', 0.0, 20000.0,
          'auxiliary electrical load P_aux added to P_l (2.38) (HVAC, 12 V loads)',
          runtime=True),
)


@jitable
def quadratic_power(t, w, k0, k1, k2, k3, k4, k5, k6):
    """P_m [W] of (2.36): (k4 + k5 ω + k6 ω²) T² + k3 ω T + k2 ω² + k1 ω + k0.

    T [N·m], ω [rad/s]; arrays, floats or compiled code (:mod:`energy_models.jit`).
    Horner in T: the per-speed coefficients first, three operations on the torque (rows of
    candidates).
    """
    return ((k4 + k5 * w + k6 * w * w) * t + k3 * w) * t + ((k2 * w + k1) * w + k0)


@dataclass(frozen=True)
class QuadraticMotor:
    """Motor map P_m = f(T_m, ω_m) (2.33) as the quadratic model (2.35)/(2.36), limits (2.37)."""

    k: tuple                   # (k_m0, ..., k_m6)
    peak_torque_nm: float      # k_m7
    base_speed_radps: float
    max_speed_radps: float
    partial_k: tuple = ()      # (k_m0, ..., k_m6) with the primary machine alone, or ()
    partial_torque_fraction: float = 1.0

    @classmethod
    def from_config(cls, cfg):
        """Build from a validated config."""
        s = cfg.section('motor')
        part = tuple(s.get('partial_k') or ())
        if part and len(part) != 7:
            raise ConfigError(f'motor.partial_k has {len(part)} values: give 7 (k_m0..k_m6) '
                              'or none')
        return cls(tuple(s[f'k_m{i}'] for i in range(7)), s['k_m7'], s['base_speed_radps'],
                   s['max_speed_radps'], part, s.get('partial_torque_fraction', 1.0))

    def electric_power(self, torque_nm, omega_radps):
        """P_m [W] of (2.36): (k4 + k5 ω + k6 ω²) T² + k3 ω T + k2 ω² + k1 ω + k0.

        With ``partial_k`` (a drive of several machines), the cheaper of two modes where the
        primary machine can deliver |T| ≤ f_p T_m,max(ω) alone (f_p =
        ``partial_torque_fraction``), else all machines::

            P_m = min(P_m(k; T, ω), P_m(k_partial; T, ω))                       (2.36b)

        (a drive controller energises the secondary machines only where that lowers the
        loss; the same minimum holds for braking, where the smaller P_m recovers more).
        """
        p = quadratic_power(torque_nm, omega_radps, *self.k)
        if not self.partial_k:
            return p
        xp = ops(torque_nm, omega_radps)
        alone = abs(torque_nm) <= self.partial_torque_fraction * self.max_torque(omega_radps)
        return xp.where(alone, xp.minimum(p, quadratic_power(torque_nm, omega_radps,
                                                             *self.partial_k)), p)

    def max_torque(self, omega_radps):
        """T_m,max = k_m7 min(ω_base, ω)/ω [N·m] (2.37), k_m7 at and below base speed."""
        xp = ops(omega_radps)
        w = abs(as_values(omega_radps, xp))
        return self.peak_torque_nm * xp.minimum(1.0,
                                                self.base_speed_radps / xp.maximum(w, 1e-12))

    def efficiency(self, torque_nm, omega_radps):
        """η_m = (T ω / P_m)^sign(T) (2.34); NaN where undefined."""
        pm = self.electric_power(torque_nm, omega_radps)
        pmech = torque_nm * omega_radps
        with np.errstate(divide='ignore', invalid='ignore'):
            eta = np.where(torque_nm >= 0, pmech / pm, pm / pmech)
        return np.where(np.isfinite(eta) & (eta > 0) & (eta <= 1.0 + 1e-12), eta, np.nan)


def motor_operation(motor, wheel_force_n, speed_mps, ratio, wheel_radius_m, efficiency,
                    regen_fraction=1.0, regen_min_speed_mps=0.0):
    """Backward motor operating point on each interval (BEV chain, (2.31)/(2.32), (2.36)).

    Traction: T_m from (2.31), clipped at T_m,max(ω) (deficit reported). Braking: the share
    k_b of the wheel force is asked from the machine (above regen_min_speed), clipped at
    T_m,min = -T_m,max; the rest goes to the friction brakes (2.14). Standstill: machine off,
    P_m = 0. Speed above ω_m,max is reported (and held there for the loss terms).

    Returns dict: motor_torque_nm, motor_speed_radps, motor_power_w, friction_brake_power_w
    (≥ 0, power dissipated by the brakes), motor_torque_clipped, motor_speed_clipped,
    motor_power_deficit_w.
    """
    xp = ops(speed_mps)
    f = as_values(wheel_force_n, xp)
    v = as_values(speed_mps, xp)
    moving = v > 0
    w = ratio * v / wheel_radius_m
    w_over = w > motor.max_speed_radps
    w = xp.minimum(w, motor.max_speed_radps)
    regen_on = moving & (f < 0) & (v >= regen_min_speed_mps)
    f_p = xp.where(f >= 0, f, xp.where(regen_on, regen_fraction * f, 0.0))
    f_p = xp.where(moving, f_p, 0.0)
    t_req = machine_torque(f_p, wheel_radius_m, ratio, efficiency)
    t_lim = motor.max_torque(w)
    t = xp.clip(t_req, -t_lim, t_lim)
    clipped = moving & (t != t_req)
    # Wheel force the machine actually provides, back through (2.31).
    f_motor = xp.where(t >= 0, t * ratio * efficiency, t * ratio / efficiency) / wheel_radius_m
    brake = xp.where(moving & (f < 0), xp.maximum(f_motor - f, 0.0) * v, 0.0)
    deficit = xp.where(moving & (f > 0), xp.maximum(f - f_motor, 0.0) * v, 0.0)
    pm = xp.where(moving, motor.electric_power(t, w), 0.0)
    return dict(motor_torque_nm=t, motor_speed_radps=xp.where(moving, w, 0.0), motor_power_w=pm,
                friction_brake_power_w=brake, motor_torque_clipped=clipped,
                motor_speed_clipped=moving & w_over, motor_power_deficit_w=deficit)


def explicit_motor_energy(motor, road, iv, ratio, wheel_radius_m, efficiency, mask=None):
    """Electric energy ∫ P_m dt [J] by the explicit form (2.42)-(2.45), traction + braking.

    Valid for k_m5 = k_m6 = 0, one mode (no ``partial_k``), k_b = 1, no torque clipping, a
    flat straight windless road
    (F_w = m_t a + C0 + C1 v + C2 v²) and η_b = 1 (so ∫P_b = ∫P_m without auxiliaries).
    σ = +1 in traction (F_w ≥ 0), -1 in braking; K = k_m4 r_w² / (η_t^(2σ) γ_m²).
    """
    k0, k1, k2, k3, k4, _, _ = motor.k
    c0, c1, c2, mt = road.c0_n, road.c1_nspm, road.c2_ns2pm2, road.inertial_mass_kg
    r, gam = wheel_radius_m, ratio
    v, a = iv.speed_mps, iv.accel_mps2
    f_w = mt * a + c0 + c1 * v + c2 * v ** 2
    moving = v > 0
    if mask is not None:
        moving &= mask
    total = 0.0
    for sigma, m in ((1, moving & (f_w >= 0)), (-1, moving & (f_w < 0))):
        if not m.any():
            continue
        e = efficiency ** sigma
        big_k = k4 * r ** 2 / (efficiency ** (2 * sigma) * gam ** 2)

        def c(i, j, m=m):
            return float(np.sum(v[m] ** i * a[m] ** j * iv.dt_s[m]))
        total += ((k0 + c0 ** 2 * big_k) * c(0, 0)
                  + (c0 * k3 / e + gam * k1 / r + 2 * c0 * c1 * big_k) * c(1, 0)
                  + (c1 * k3 / e + gam ** 2 * k2 / r ** 2 + c1 ** 2 * big_k
                     + 2 * c0 * c2 * big_k) * c(2, 0)
                  + (c2 * k3 / e + 2 * c1 * c2 * big_k) * c(3, 0)
                  + (c2 ** 2 * big_k) * c(4, 0)
                  + (2 * c0 * big_k * mt) * c(0, 1)
                  + (k3 * mt / e + 2 * c1 * big_k * mt) * c(1, 1)
                  + (2 * c2 * big_k * mt) * c(2, 1)
                  + (big_k * mt ** 2) * c(0, 2))
    return total


def check_motor(values):
    """Cross-parameter rules of the machine (used by the config validator)."""
    if values['vehicle.powertrain'] not in _EM:
        return
    if values.get('motor.partial_k') and values['vehicle.powertrain'] != 'bev':
        raise ConfigError('motor.partial_k (a multi-machine drive, (2.36b)) is supported for '
                          f"vehicle.powertrain bev only, not {values['vehicle.powertrain']}")
    if values['motor.base_speed_radps'] >= values['motor.max_speed_radps']:
        raise ConfigError(f"motor.base_speed_radps = {values['motor.base_speed_radps']:g} must "
                          f"be below motor.max_speed_radps = {values['motor.max_speed_radps']:g}")
