"""The cyclist: metabolic power (2.58), (2.63)-(2.64), fatigue (2.65)-(2.66) and W′ balance.

Units: W, J, s, rad/s, N. Rider mechanical power P_c ≥ 0 (a rider does not absorb power:
braking is done by the brakes), cadence ω_c [rad/s] (0 when freewheeling).

Metabolic power, Willans form (2.63): ``P_h = P_c / e_h(ω_c) + P_h,0(ω_c)`` with

- net (delta) efficiency ``e_h(ω) = e_ref + s_e (ω - ω_ref)``, clipped to [0.05, 0.45].
  Defaults e_ref = 0.25 at ω_ref = 90 rpm, s_e = 0.007 s/rad (+0.03 from 60 to 100 rpm):
  delta efficiency of trained cyclists is about 0.21-0.25 and rises with cadence (Coyle et
  al. 1992, Med Sci Sports Exerc 24:782; Sidossis, Horowitz & Coyle 1992, Int J Sports Med
  13:407; review: Ettema & Lorås 2009, Eur J Appl Physiol 106:1). The slope is a round value
  in that direction and size, not a fit.
- freewheeling (zero-work) cost ``P_h,0(ω) = P_rest + k_0 ω³``: resting seated ~0.30 L/min O₂
  (≈105 W for a 75 kg rider, 1.2 MET) and an internal-work cost of unloaded pedalling that
  rises steeply, about with the cube of the pedal rate (Francescato, Girardis & di Prampero
  1995, Eur J Appl Physiol 72:51); k_0 = 0.188 W s³/rad³ gives ≈0.75 L/min total at 90 rpm and
  ≈1.4 L/min at 120 rpm (chosen for the gross efficiencies below, order of magnitude of the
  published zero-load uptakes).

These give a gross efficiency (2.64) η_h = P_c/P_h of 19-21 % at 200-300 W and 80-90 rpm,
increasing with power and decreasing with cadence, as the sheet says (gross efficiency of
18-24 %: Ettema & Lorås 2009). Oxygen uptake: V̇O₂ = P_h / 20.9 kJ/L (energy equivalent of
O₂ at a respiratory exchange ratio of ~0.96; 20.2-21.1 kJ/L for RER 0.82-1.0).

Fatigue (2.65)/(2.66), written for the state of fatigue ξ_h directly. With
F_max = F̄ - ξ (F̄ - F_aer) the two branches of (2.65) become::

    dξ/dt =  k_fat (1 - ξ)     if F_c ≥ F_aer      (F_max decays towards F_aer)
    dξ/dt = -k_rec ξ           otherwise           (F_max recovers towards the MVC F̄)

exact for a constant pedal force over an interval: ξ⁺ = 1 - (1 - ξ) e^(-k_fat Δt), resp.
ξ⁺ = ξ e^(-k_rec Δt). ξ stays in [0, 1]. Forces: F_c = P_c / (l_c ω_c) (2.59);
F_aer = CP / (l_c ω_ref) (the force that sustains CP at the reference cadence);
F̄ = P_max / (l_c ω_ref) (maximal voluntary force from rest, given as the maximal power at the
reference cadence). The crank length cancels in every ratio, so the model works with the
power equivalents Π = F l_c ω_ref (Π_aer = CP, Π̄ = P_max).

Calibration of k_fat/k_rec to CP and W′ (derivation): under a constant force with excess
x = Π_c - CP > 0, starting rested, ξ(t) = 1 - e^(-k_fat t) and exhaustion (F_max = F_c,
i.e. ξ = 1 - x/D with D = P_max - CP) comes at t_lim = ln(D/x) / k_fat. The critical-power
model says t_lim = W′/(P - CP) = W′/x (Monod & Scherrer 1965; Jones et al. 2010). Equating::

    k_fat(x) = (x / W′) ln(D / x)            for 0 < x ≤ D/e
    k_fat(x) = D / (e W′)                    for x > D/e  (held at its maximum)

so (2.65) reproduces the CP model's time to exhaustion exactly for efforts longer than
e W′/D (≈ 70 s for CP 250 W, W′ 20 kJ, P_max 1100 W: the whole validity range of the CP
model, ~2-15 min), and k_fat increases with the relative force ratio x/F̄ there, as the sheet
states. Recovery: k_rec = 1/τ_W′ with Skiba's recovery time constant τ_W′ = 546 e^(-0.01 D_CP)
+ 316 s at D_CP = CP - Π_c (Skiba et al. 2012, Med Sci Sports Exerc 44:1526), so F_max
recovers at the rate W′ is observed to recover; or a constant k_rec.

W′ balance (cycling analytics; W′ = AWC of the sheet):

- Skiba differential (Skiba, Fulford, Clarke, Vanhatalo & Jones 2015, Eur J Appl Physiol
  115:703): dW′bal/dt = -(P - CP) for P ≥ CP, = (W′ - W′bal)(CP - P)/W′ for P < CP. Exact
  per interval (linear above CP, exponential below). Constant P > CP from full: t = W′/(P-CP).
- Skiba integral (Skiba et al. 2012): W′bal(t) = W′ - ∫₀ᵗ W′exp(u) e^(-(t-u)/τ) du with
  W′exp = max(P - CP, 0), τ = 546 e^(-0.01 D_CP) + 316. The recursive form that runs online:
  E⁺ = E e^(-Δt/τ) + W′exp τ (1 - e^(-Δt/τ)), W′bal = W′ - E (exact for power held over the
  interval). D_CP is CP minus the mean power of the intervals below CP *so far* (the original
  uses the whole session, which is not causal; CP when none has been seen yet).
- Bartram: the same integral form with τ = 2287.2 D_CP^(-0.688) s, fitted on elite cyclists
  (Bartram, Thomasson, Owens, Galbraith & Clark 2018, Int J Sports Physiol Perform 13:724).

W′bal is not clipped: below zero means CP/W′ are set too low for this rider, and is reported.

All sequential recursions here are first-order linear, x⁺ = a x + b, with a ∈ [0, 1]; the
batch path solves them with a parallel prefix scan (:func:`linear_recurrence`), the online
path with the same formula on one interval, so both agree to round-off.
"""
from dataclasses import dataclass
import math

import numpy as np

from .elementwise import as_values, ops

from .params import ConfigError, FLOAT, Param, STR

RPM = 2.0 * math.pi / 60.0
O2_ENERGY_JPL = 20.9e3
WBAL_MODELS = ('differential', 'integral', 'bartram')    # W′ balance models
# (model, its state key, its output key), built once: the online step makes no strings
_WBAL_KEYS = tuple((m, 'wbal_' + m + '_j', 'w_prime_balance_' + m + '_j') for m in WBAL_MODELS)

PARAMETERS = (
    Param('cyclist.body_mass_kg', FLOAT, 75.0, 'kg', 25.0, 200.0,
          'rider body mass (part of vehicle.mass_kg, which is rider + bicycle + load)'),
    Param('cyclist.delta_efficiency', FLOAT, 0.25, '-', 0.10, 0.40,
          'net (delta) efficiency e_h of (2.63) at the reference cadence'),
    Param('cyclist.efficiency_slope_s_per_rad', FLOAT, 0.007, 's/rad', -0.05, 0.05,
          'change of e_h per rad/s of cadence (e_h rises with cadence)'),
    Param('cyclist.reference_cadence_radps', FLOAT, 90 * RPM, 'rad/s', 3.0, 16.0,
          'reference cadence ω_ref (90 rpm = 9.42 rad/s) for e_h and for the fatigue forces'),
    Param('cyclist.rest_power_w', FLOAT, 105.0, 'W', 30.0, 300.0,
          'metabolic power at rest on the bike, P_h,0(0) of (2.63)'),
    Param('cyclist.freewheel_coefficient', FLOAT, 0.188, 'W*s^3/rad^3', 0.0, 2.0,
          'k_0 of P_h,0(ω) = P_rest + k_0 ω³ (cost of unloaded pedalling)'),
    Param('cyclist.o2_energy_jpl', FLOAT, O2_ENERGY_JPL, 'J/L', 19000.0, 22000.0,
          'energy equivalent of oxygen (2.58), for the oxygen-uptake output'),
    Param('cyclist.critical_power_w', FLOAT, 250.0, 'W', 30.0, 700.0,
          'critical power CP (maximal sustainable aerobic power)', runtime=True),
    Param('cyclist.w_prime_j', FLOAT, 20000.0, 'J', 1000.0, 80000.0,
          "W′ = AWC, the finite work capacity above CP", runtime=True),
    Param('cyclist.max_power_w', FLOAT, 1100.0, 'W', 100.0, 3000.0,
          'maximal power from rest at the reference cadence (sets the MVC force F̄ of 2.65)'),
    Param('cyclist.fatigue_basis', STR, 'force', choices=('force', 'power'),
          description='fatigue driven by the pedal force P_c/(l_c ω_c) (2.59) as the sheet, '
                      'or by power (force at the reference cadence)'),
    Param('cyclist.recovery_model', STR, 'skiba', choices=('skiba', 'constant'),
          description='k_rec of (2.65): 1/τ_W′(CP - P) of Skiba 2012, or a constant'),
    Param('cyclist.recovery_rate_per_s', FLOAT, 1.0 / 400.0, '1/s', 1e-5, 1.0,
          'constant k_rec when cyclist.recovery_model = constant'),
    Param('cyclist.wbal_model', STR, 'differential',
          choices=('differential', 'integral', 'bartram'),
          description="W′ balance published as w_prime_balance_j: Skiba 2015 differential, "
                      'Skiba 2012 integral, or the integral with Bartram 2018 τ'),
    Param('cyclist.fatigue_init', FLOAT, 0.0, '-', 0.0, 1.0,
          'state of fatigue ξ_h at start (used when no saved state exists)'),
)


def check_cyclist(values):
    """Cross-parameter rules of the rider (used by the config validator)."""
    if values['vehicle.powertrain'] not in ('bicycle', 'ebike'):
        return
    cp, pmax = values['cyclist.critical_power_w'], values['cyclist.max_power_w']
    if pmax < 1.5 * cp:
        raise ConfigError(f'cyclist.max_power_w = {pmax:g} must be at least 1.5 × '
                          f'cyclist.critical_power_w = {cp:g} (maximal power from rest)')
    if values['vehicle.mass_kg'] < values['cyclist.body_mass_kg'] + 3.0:
        raise ConfigError(
            f"vehicle.mass_kg = {values['vehicle.mass_kg']:g} must include the rider "
            f"(cyclist.body_mass_kg = {values['cyclist.body_mass_kg']:g}) and the bicycle")


# ----------------------------------------------------------------- metabolic model (2.63)


def delta_efficiency(omega_c, e_ref=0.25, slope=0.007, omega_ref=90 * RPM):
    """Net efficiency e_h(ω_c) of (2.63), linear in cadence, clipped to [0.05, 0.45] [-]."""
    xp = ops(omega_c)
    return _delta_efficiency(as_values(omega_c, xp), xp, e_ref, slope, omega_ref)


def _delta_efficiency(w, xp, e_ref, slope, omega_ref):
    """:func:`delta_efficiency` of cadence values ``w`` of the namespace ``xp``."""
    return xp.clip(e_ref + slope * (w - omega_ref), 0.05, 0.45)


def freewheel_power(omega_c, rest_power_w=105.0, k0=0.188):
    """P_h,0(ω_c) = P_rest + k_0 ω_c³ [W]: metabolic power of zero-work pedalling (2.63)."""
    return _freewheel_power(as_values(omega_c, ops(omega_c)), rest_power_w, k0)


def _freewheel_power(w, rest_power_w, k0):
    """:func:`freewheel_power` of cadence values ``w`` (floats or an array)."""
    return rest_power_w + k0 * abs(w) ** 3


def metabolic_power(p_c, omega_c, e_ref=0.25, slope=0.007, omega_ref=90 * RPM,
                    rest_power_w=105.0, k0=0.188):
    """P_h = P_c / e_h(ω_c) + P_h,0(ω_c) [W] (2.63); negative P_c counts as 0."""
    xp = ops(p_c, omega_c)
    return _metabolic_power(xp.maximum(as_values(p_c, xp), 0.0), as_values(omega_c, xp), xp,
                            e_ref, slope, omega_ref, rest_power_w, k0)


def _metabolic_power(p, w, xp, e_ref, slope, omega_ref, rest_power_w, k0):
    """(2.63) for rider power values p ≥ 0 and cadence values w of the namespace ``xp``."""
    return (p / _delta_efficiency(w, xp, e_ref, slope, omega_ref)
            + _freewheel_power(w, rest_power_w, k0))


def gross_efficiency(p_c, p_h):
    """η_h = P_c / P_h (2.64)."""
    return np.asarray(p_c, dtype=float) / np.asarray(p_h, dtype=float)


def oxygen_uptake_lpmin(p_h, o2_energy_jpl=O2_ENERGY_JPL):
    """V̇O₂ [L/min] from metabolic power (2.58): P_h / (energy per litre of O₂) × 60."""
    return _oxygen_uptake_lpmin(as_values(p_h, ops(p_h)), o2_energy_jpl)


def _oxygen_uptake_lpmin(p_h, o2_energy_jpl):
    """:func:`oxygen_uptake_lpmin` of metabolic power values (floats or an array)."""
    return 60.0 * p_h / o2_energy_jpl


# ----------------------------------------------------------------- recursions


def linear_recurrence(a, b, x0):
    """Solve x_k+1 = a_k x_k + b_k for k = 0..n-1; returns (x_1..x_n, x_n).

    Hillis-Steele prefix scan of the affine maps (A, B) ∘ (a, b) = (A a, A b + B): log2(n)
    vectorised passes, only products and sums (stable for 0 ≤ a ≤ 1, no division). For one
    interval it is exactly a_0 x_0 + b_0, which is what the online path computes (floats
    a, b: one interval, (x_1, x_1)).
    """
    return _linear_recurrence(a, b, x0, ops(a, b))


def _linear_recurrence(a, b, x0, xp):
    """:func:`linear_recurrence` with the namespace ``xp`` of ``a`` and ``b`` known."""
    if xp is not np:
        x = a * x0 + b
        return x, x
    big_a = np.array(a, dtype=float)
    big_b = np.array(b, dtype=float)
    n = len(big_a)
    if n == 0:
        return big_a, float(x0)
    d = 1
    while d < n:
        a_prev, b_prev = big_a[:-d].copy(), big_b[:-d].copy()
        big_b[d:] = big_a[d:] * b_prev + big_b[d:]
        big_a[d:] = big_a[d:] * a_prev
        d *= 2
    x = big_a * x0 + big_b
    return x, float(x[-1])


def tau_skiba(d_cp_w):
    """Skiba 2012 W′ recovery time constant τ = 546 e^(-0.01 D_CP) + 316 [s]."""
    xp = ops(d_cp_w)
    return _tau_skiba(as_values(d_cp_w, xp), xp)


def _tau_skiba(d, xp):
    """:func:`tau_skiba` of D_CP values ``d`` of the namespace ``xp``."""
    return 546.0 * xp.exp(-0.01 * d) + 316.0


def tau_bartram(d_cp_w):
    """Bartram 2018 W′ recovery time constant τ = 2287.2 D_CP^(-0.688) [s] (D_CP ≥ 1 W)."""
    xp = ops(d_cp_w)
    return 2287.2 * xp.maximum(as_values(d_cp_w, xp), 1.0) ** -0.688


def running_dcp(p_w, dt_s, cp_w, work0_j=0.0, time0_s=0.0):
    """Causal D_CP per interval: CP - mean power of the intervals below CP so far (inclusive).

    ``work0_j``/``time0_s`` carry the sums of earlier intervals (state). CP when none yet.
    Returns (d_cp, work_sum, time_sum) with the sums after the last interval (floats p_w,
    dt_s: one interval).
    """
    if ops(p_w, dt_s) is not np:
        below = p_w < cp_w
        work = work0_j + (p_w * dt_s if below else 0.0)
        time = time0_s + (dt_s if below else 0.0)
        return cp_w - (work / time if time > 0 else 0.0), work, time
    p = np.asarray(p_w, dtype=float)
    below = p < cp_w
    work = work0_j + np.cumsum(np.where(below, p * dt_s, 0.0))
    time = time0_s + np.cumsum(np.where(below, dt_s, 0.0))
    with np.errstate(invalid='ignore', divide='ignore'):
        mean = np.where(time > 0, work / np.where(time > 0, time, 1.0), 0.0)
    last_w = float(work[-1]) if len(p) else float(work0_j)
    last_t = float(time[-1]) if len(p) else float(time0_s)
    return cp_w - mean, last_w, last_t


def wbal_differential(p_w, dt_s, cp_w, w_prime_j, wbal0_j):
    """Skiba 2015 differential W′bal [J] at the end of each interval, and the last value."""
    xp = ops(p_w, dt_s)
    return _wbal_differential(as_values(p_w, xp), dt_s, cp_w, w_prime_j, wbal0_j, xp)


def _wbal_differential(p, dt_s, cp_w, w_prime_j, wbal0_j, xp):
    """:func:`wbal_differential` of power values ``p`` of the namespace ``xp``."""
    above = p >= cp_w
    # deficit D = W′ - W′bal: D⁺ = D + (P - CP) Δt above CP, D e^(-(CP-P) Δt / W′) below
    a = xp.where(above, 1.0, xp.exp(-(cp_w - p) * dt_s / w_prime_j))
    b = xp.where(above, (p - cp_w) * dt_s, 0.0)
    deficit, last = _linear_recurrence(a, b, w_prime_j - wbal0_j, xp)
    return w_prime_j - deficit, w_prime_j - last


def wbal_integral(p_w, dt_s, cp_w, w_prime_j, wbal0_j, tau_s):
    """Skiba 2012 integral W′bal [J] in recursive form with τ per interval, and the last value.

    Expended E = W′ - W′bal: E⁺ = E e^(-Δt/τ) + max(P - CP, 0) τ (1 - e^(-Δt/τ)).
    """
    xp = ops(p_w, dt_s)
    return _wbal_integral(as_values(p_w, xp), as_values(dt_s, xp), cp_w, w_prime_j, wbal0_j,
                          tau_s, xp)


def _wbal_integral(p, dt, cp_w, w_prime_j, wbal0_j, tau_s, xp):
    """:func:`wbal_integral` of power and duration values of the namespace ``xp``."""
    x = -dt / tau_s
    a = xp.exp(x)
    b = xp.maximum(p - cp_w, 0.0) * tau_s * -xp.expm1(x)     # 1 - a without cancellation
    expended, last = _linear_recurrence(a, b, w_prime_j - wbal0_j, xp)
    return w_prime_j - expended, w_prime_j - last


def fatigue_rate(excess_w, span_w, w_prime_j):
    """k_fat [1/s] calibrated to the CP model: (x/W′) ln(D/x), held at D/(e W′) for x > D/e.

    x = Π_c - CP ≥ 0 (power-equivalent force excess), D = P_max - CP. k_fat(0) = 0.
    """
    xp = ops(excess_w)
    return _fatigue_rate(as_values(excess_w, xp), span_w, w_prime_j, xp)


def _fatigue_rate(excess, span_w, w_prime_j, xp):
    """:func:`fatigue_rate` of excess values of the namespace ``xp``."""
    x = xp.clip(excess, 0.0, span_w / math.e)
    return xp.where(x > 0, x * xp.log(span_w / xp.where(x > 0, x, 1.0)), 0.0) / w_prime_j


def time_to_exhaustion(power_w, cp_w, w_prime_j):
    """CP-model time to exhaustion t = W′/(P - CP) [s] (inf at or below CP)."""
    p = np.asarray(power_w, dtype=float)
    with np.errstate(divide='ignore'):
        return np.where(p > cp_w, w_prime_j / np.where(p > cp_w, p - cp_w, 1.0), np.inf)


# ----------------------------------------------------------------- the rider


@dataclass(frozen=True)
class Cyclist:
    """Rider parameters: metabolic model, CP/W′, fatigue calibration."""

    e_ref: float = 0.25
    e_slope: float = 0.007
    omega_ref: float = 90 * RPM
    rest_power_w: float = 105.0
    k0: float = 0.188
    o2_energy_jpl: float = O2_ENERGY_JPL
    cp_w: float = 250.0
    w_prime_j: float = 20000.0
    p_max_w: float = 1100.0
    crank_length_m: float = 0.1725
    fatigue_basis: str = 'force'
    recovery_model: str = 'skiba'
    recovery_rate_per_s: float = 1.0 / 400.0
    wbal_model: str = 'differential'
    body_mass_kg: float = 75.0

    @classmethod
    def from_config(cls, cfg):
        """Build from a validated config (crank length from ``bicycle.crank_length_m``)."""
        s = cfg.section('cyclist')
        return cls(s['delta_efficiency'], s['efficiency_slope_s_per_rad'],
                   s['reference_cadence_radps'], s['rest_power_w'], s['freewheel_coefficient'],
                   s['o2_energy_jpl'], s['critical_power_w'], s['w_prime_j'], s['max_power_w'],
                   cfg['bicycle.crank_length_m'], s['fatigue_basis'], s['recovery_model'],
                   s['recovery_rate_per_s'], s['wbal_model'], s['body_mass_kg'])

    def metabolic_power(self, p_c, omega_c):
        """P_h [W] (2.63) with this rider's parameters."""
        return metabolic_power(p_c, omega_c, self.e_ref, self.e_slope, self.omega_ref,
                               self.rest_power_w, self.k0)

    def pedal_force(self, p_c, omega_c):
        """Mean tangential pedal force F_c = P_c / (l_c ω_c) [N] (2.59); 0 when not pedalling."""
        xp = ops(p_c, omega_c)
        return self._forces(xp.maximum(as_values(p_c, xp), 0.0), as_values(omega_c, xp), xp)[0]

    def force_equivalent_power(self, p_c, omega_c):
        """Π_c = F_c l_c ω_ref [W]: the pedal force as the power it gives at ω_ref."""
        xp = ops(p_c, omega_c)
        return self._forces(xp.maximum(as_values(p_c, xp), 0.0), as_values(omega_c, xp), xp)[1]

    def _forces(self, p, w, xp):
        """(F_c [N] (2.59), Π_c [W]) for rider power p ≥ 0 and cadence w (values of ``xp``)."""
        turning = w > 0
        w_div = xp.where(turning, w, 1.0)
        force = xp.where(turning, p / (self.crank_length_m * w_div), 0.0)
        if self.fatigue_basis == 'power':
            return force, p
        return force, xp.where(turning, p * self.omega_ref / w_div, p)

    def fatigue_coefficients(self, pi_c, dt_s):
        """(a, b) of ξ⁺ = a ξ + b on each interval (exact solution of (2.65) in ξ_h)."""
        return self._fatigue_coefficients(pi_c, dt_s, ops(pi_c, dt_s))

    def _fatigue_coefficients(self, pi_c, dt_s, xp):
        """:meth:`fatigue_coefficients` with the namespace ``xp`` of the values known."""
        span = self.p_max_w - self.cp_w
        fat = pi_c >= self.cp_w
        k_fat = _fatigue_rate(pi_c - self.cp_w, span, self.w_prime_j, xp)
        if self.recovery_model == 'skiba':
            k_rec = 1.0 / _tau_skiba(xp.maximum(self.cp_w - pi_c, 0.0), xp)
        else:
            k_rec = self.recovery_rate_per_s if xp is not np else np.full(
                np.shape(pi_c), self.recovery_rate_per_s)
        x = -xp.where(fat, k_fat, k_rec) * dt_s
        return xp.exp(x), xp.where(fat, -xp.expm1(x), 0.0)   # 1 - a without cancellation

    def evaluate(self, p_c, omega_c, dt_s, state, models=WBAL_MODELS):
        """Rider outputs on each interval and the rider state after the last one.

        ``state``: dict with fatigue, wbal_differential_j, wbal_integral_j, wbal_bartram_j,
        sub_cp_work_j, sub_cp_time_s. ``models``: the W′ balance models to evaluate (of
        :data:`WBAL_MODELS`; the configured ``wbal_model`` always is): each gives the output
        ``w_prime_balance_<model>_j`` and its state ``wbal_<model>_j``; a model not evaluated
        has NaN in the new state (not tracked). Returns (outputs dict, new state dict).
        Arrays, or floats for one interval.
        """
        xp = ops(p_c, omega_c, dt_s)
        p = xp.maximum(as_values(p_c, xp), 0.0)
        w = as_values(omega_c, xp)
        dt = as_values(dt_s, xp)
        p_h = _metabolic_power(p, w, xp, self.e_ref, self.e_slope, self.omega_ref,
                               self.rest_power_w, self.k0)
        force, pi_c = self._forces(p, w, xp)
        a, b = self._fatigue_coefficients(pi_c, dt, xp)
        xi, xi_last = _linear_recurrence(a, b, state['fatigue'], xp)
        xi = xp.clip(xi, 0.0, 1.0)
        span = self.p_max_w - self.cp_w
        pi_max = self.p_max_w - xi * span          # F_c,max as power equivalent
        d_cp, work, time = running_dcp(p, dt, self.cp_w, state['sub_cp_work_j'],
                                       state['sub_cp_time_s'])
        new = dict(fatigue=min(max(xi_last, 0.0), 1.0), wbal_differential_j=math.nan,
                   wbal_integral_j=math.nan, wbal_bartram_j=math.nan, sub_cp_work_j=work,
                   sub_cp_time_s=time)
        out = dict(
            cyclist_power_w=p, cadence_radps=w, metabolic_power_w=p_h,
            gross_efficiency=xp.where(p_h > 0, p / p_h, 0.0),
            oxygen_uptake_lpmin=_oxygen_uptake_lpmin(p_h, self.o2_energy_jpl),
            pedal_force_n=force, fatigue=xi,
            max_pedal_force_n=pi_max * (1.0 / (self.crank_length_m * self.omega_ref)),
            exhausted=(pi_c > self.cp_w) & (pi_max <= pi_c))
        chosen = None
        for model, key, out_key in _WBAL_KEYS:
            if model != self.wbal_model and model not in models:
                continue
            if model == 'differential':
                wb, new[key] = _wbal_differential(p, dt, self.cp_w, self.w_prime_j, state[key],
                                                  xp)
            else:
                tau = _tau_skiba(d_cp, xp) if model == 'integral' else tau_bartram(d_cp)
                wb, new[key] = _wbal_integral(p, dt, self.cp_w, self.w_prime_j, state[key], tau,
                                              xp)
            out[out_key] = wb
            if model == self.wbal_model:
                chosen = wb
        out.update(w_prime_balance_j=chosen, w_prime_depleted=chosen < 0.0)
        return out, new

    def rest(self, state, duration_s, models=WBAL_MODELS):
        """Rider state after a pause of ``duration_s`` with P_c = 0, e.g. a stop in a ride."""
        if duration_s <= 0:
            return dict(state)
        _, new = self.evaluate(np.zeros(1), np.zeros(1), np.array([float(duration_s)]), state,
                               models)
        new['sub_cp_work_j'], new['sub_cp_time_s'] = state['sub_cp_work_j'], state['sub_cp_time_s']
        return new

    def initial_state(self, fatigue=0.0):
        """Rested rider: ξ_h = fatigue, W′bal = W′ for every model."""
        return dict(fatigue=float(fatigue), wbal_differential_j=self.w_prime_j,
                    wbal_integral_j=self.w_prime_j, wbal_bartram_j=self.w_prime_j,
                    sub_cp_work_j=0.0, sub_cp_time_s=0.0)
