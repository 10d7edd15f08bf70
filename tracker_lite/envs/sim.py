"""The ODE of one finger joint driven by an antagonistic pair of thin McKibben muscles.

Model, per muscle i with sign s_i (+1 flexor):
  pressure   u -> pure delay T_d -> p' = sat_R((u~ - p) / tau),  tau = tau_up if u~ >= p else tau_dn
  strain     eps = clip(eps0 + s r (theta - theta_n) / L0, -0.10, 0.45),   v = s r omega
  force      F_s = eta pi r0^2 (p - P_th)_+ [a (1 - k eps)^2 - b] - K_el eps + K_lock (eps_lock - eps)_+
  hysteresis z' = chi (v / Delta)(1 - z sgn v),  F_c = F_c0 + h eta pi r0^2 (p - P_th)_+ (a - b)
  tendon     T = (F_s - F_c z - c_v v)_+
  joint      I omega' = sum s r T - K_j (theta - theta_r) - b_j omega - tau_c tanh(omega / omega_s)
                        + G c_g cos(theta + phi0) + stops + end-range stiffening + tremor
                        - k_s s                          (joint stiction, when fric_tau0 > 0)
  stiction   s' = omega, except s is held at +-s_max(p) once it reaches it: s_max = (tau0 + c (p_f + p_e)) / k_s

Integration. Within a control period the delayed command is piecewise constant, so the period
is cut at the delay switch and at the sensor sampling instant, and each piece is split into
equal substeps of at most `dt`. Over a substep the pressure lag (with its slew limit) is solved
exactly; the mechanical state (theta, omega, z_f, z_e) takes one classical RK4 step in which
the pressure is interpolated linearly between its exact start and end values. `stability_bound`
documents the largest dt we accept: RK4 is stable for |lambda dt| < 2.78 on the real axis and
2.83 on the imaginary axis; we require |lambda_max dt| <= 2.5 for the stiffest linearised mode
(stops, braid lock, Dahl pre-sliding stiffness and all damping together) and for the Dahl rate
r |omega| / Delta at omega = 20 rad/s (z is clipped to [-1, 1], so faster motion stays bounded).
Accuracy is a separate matter: the presets use dt = 1 ms (MANIP) and 2 ms (HUMAN), where a run
stays within 0.1 deg of the same run at dt/2 (tests/envs/test_properties.py). The right-hand side
uses plain `math` on Python floats; numpy scalars would cost about 10x.

Where this departs from muscle_sim.md, and why:
- The stops are one-sided springs whose damping ramps in over the first `lim_ramp` (2 deg) of
  penetration (a continuous Hunt-Crossley-like contact): a damping force that jumps on contact
  cuts RK4 to first order at every impact (MANIP bang-bang runs then missed 0.1 deg at dt/2).
- HUMAN soft limit: K_lim = 10 N m/rad, B_lim = 0.03 N m s/rad instead of 1 N m/rad, so the
  extensor at P_max stays within 2 deg of the limit (property 11).
- Joint damping exponent q = 1 only (q < 1 is stiff at omega = 0 and optional in the spec).
- The IMU bias restarts at 0 at every env reset (the host re-zeroes the glove per episode).
- Pressure sensors read p at the period's end (L_p = 0); the angle sensor has its latency.
- Joint stiction (not in muscle_sim.md's joint; its Maxwell-slip slot, one element with a bristle
  damper c_s as in LuGre, which keeps the stiff stuck mode from ringing): while stuck, the element
  is a spring-damper -k_s s - c_s omega inside the RK4 stages; while slipping (|s| at its limit and
  moving outward) its torque is the held slip torque. After each substep s is advanced by the
  joint motion and clipped to the pressure-dependent limit. The stuck mode counts in the RK4
  stability bound. With fric_tau0 = fric_per_pa = 0 the element is not evaluated at all.
"""
from __future__ import annotations

import math
import time
from collections import deque
import numpy as np

from .params import RAD, SimParams

EPS_MIN, EPS_MAX = -0.10, 0.45      # strain clamp guarding the quadratic force law
STAB_LIMIT = 2.5                    # |lambda_max| * dt allowed for RK4 (stability radius ~2.78)
OMEGA_REF = 20.0                    # rad/s, joint speed at which the Dahl rate r |omega| / Delta counts


# ---------------------------------------------------------------------------- static laws
def braid_coeffs(m) -> tuple[float, float, float]:
    """(a, b, eta pi r0^2) of a muscle: a = 3 / tan^2 beta0, b = 1 / sin^2 beta0."""
    beta = m.beta0_deg * RAD
    return 3.0 / math.tan(beta) ** 2, 1.0 / math.sin(beta) ** 2, m.eta * math.pi * m.r0 ** 2


def static_force(m, eps: float, p: float) -> float:
    """Static muscle force F_s (N) at contraction eps and gauge pressure p (Pa), no friction."""
    a, b, ka = braid_coeffs(m)
    e = min(max(eps, EPS_MIN), EPS_MAX)
    x = 1.0 - m.k * e
    f = ka * max(p - m.p_th, 0.0) * (a * x * x - b) - m.k_el * e
    if e < m.eps_lock:
        f += m.k_lock * (m.eps_lock - e)
    return f


def friction_force(m, p: float) -> float:
    """Coulomb level F_c(p) (N) of the braid friction element at pressure p (Pa)."""
    a, b, ka = braid_coeffs(m)
    return m.f_c0 + m.h * ka * max(p - m.p_th, 0.0) * (a - b)


def free_contraction(m, p: float) -> float:
    """Contraction at which F_s = 0 at pressure p (bisection on [0, EPS_MAX])."""
    lo, hi = 0.0, EPS_MAX
    if static_force(m, lo, p) <= 0.0:
        return 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if static_force(m, mid, p) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _muscle_stiffness_max(m, p_max: float) -> float:
    """Largest |dF_s/d eps| (N per unit strain) over the strain clamp at p_max."""
    a, b, ka = braid_coeffs(m)
    A = ka * max(p_max - m.p_th, 0.0)
    return 2.0 * a * m.k * A * (1.0 - m.k * EPS_MIN) + m.k_el + m.k_lock


def stability_bound(params: SimParams) -> float:
    """Largest RK4 substep (s) accepted: |lambda_max| dt <= STAB_LIMIT for the stiffest mode."""
    j = params.joints[0]
    stiff = j.k_j + j.k_lim + abs(j.k_x) / max(j.theta_x, 1e-9) * 3.0
    damp = j.b_j + j.b_lim + (j.tau_c / j.omega_s if j.tau_c else 0.0)
    for m in params.muscles:
        g = m.r * m.r / m.L0
        stiff += g * _muscle_stiffness_max(m, params.p_max)
        stiff += m.r * m.r * friction_force(m, params.p_max) / m.delta   # Dahl pre-sliding
        damp += m.c_v * m.r * m.r
    if j.fric_tau0 or j.fric_per_pa:          # the stuck stiction element: spring-damper on the joint
        stiff += j.fric_k
        damp += j.fric_c
    c, k = abs(damp) / j.inertia, abs(stiff) / j.inertia
    disc = c * c - 4.0 * k
    lam = 0.5 * (c + math.sqrt(disc)) if disc > 0.0 else math.sqrt(k)
    lam = max([lam] + [m.r * OMEGA_REF / m.delta for m in params.muscles])   # Dahl z rate
    return STAB_LIMIT / lam


def check_params(params: SimParams) -> None:
    """Refuse parameter sets the kernel cannot integrate, with a message naming the field."""
    if params.n_joints != 1 or params.n_muscles != 2:
        raise NotImplementedError(
            f"the simulator kernel handles 1 joint and 2 muscles, got {params.n_joints} joints and "
            f"{params.n_muscles} muscles; the spaces and params are ready for n x m, the ODE is not yet")
    j = params.joints[0]
    bad = []
    if not j.inertia > 0:
        bad.append("joints[0].inertia must be > 0")
    if j.tau_c and j.omega_s < 0.1:
        bad.append("joints[0].omega_s must be >= 0.1 rad/s (else the tanh friction is the stiffest term)")
    if j.b_j < 0 or j.b_lim < 0 or j.tau_c < 0 or j.k_lim < 0 or j.k_j < 0:
        bad.append("joint damping, friction and stiffness must be >= 0")
    if not j.theta_min < j.theta_max:
        bad.append("joints[0].theta_min must be < theta_max")
    if j.fric_tau0 < 0 or j.fric_per_pa < 0 or not j.fric_k > 0:
        bad.append("joints[0].fric_tau0 and fric_per_pa must be >= 0 and fric_k > 0")
    elif j.fric_c < 0:
        bad.append("joints[0].fric_c must be >= 0")
    for i, m in enumerate(params.muscles):
        for name in ("r", "L0", "r0", "tau_up", "tau_dn", "slew", "delta"):
            if not getattr(m, name) > 0:
                bad.append(f"muscles[{i}].{name} must be > 0")
        if m.k < 1.0:
            bad.append(f"muscles[{i}].k (Tondu-Lopez) must be >= 1")
        if m.t_delay < 0 or m.h < 0 or m.f_c0 < 0 or m.c_v < 0:
            bad.append(f"muscles[{i}]: t_delay, h, f_c0, c_v must be >= 0")
        if abs(m.sign) != 1.0:
            bad.append(f"muscles[{i}].sign must be +1 or -1")
    if params.dt <= 0:
        bad.append("dt must be > 0")
    if bad:
        raise ValueError("invalid simulator parameters: " + "; ".join(bad))
    bound = stability_bound(params)
    if params.dt > bound * (1 + 1e-12):
        raise ValueError(f"dt = {params.dt * 1e3:.3f} ms is above the RK4 stability bound "
                         f"{bound * 1e3:.3f} ms for these parameters; use dt <= {bound * 1e3:.3f} ms "
                         f"(or safe_dt(params))")


def safe_dt(params: SimParams, period: float = 0.1) -> float:
    """The preset's dt, lowered to a divisor of the period when the stability bound requires it."""
    bound = stability_bound(params)
    if params.dt <= bound:
        return params.dt
    return period / math.ceil(period / bound)


# ------------------------------------------------------------------------------ the kernel
def _lag(p: float, u: float, h: float, tup: float, tdn: float, cup: float, cdn: float, R: float) -> float:
    """Exact solution over h of p' = sat_R((u - p) / tau) with tau switching on sign(u - p)."""
    e = u - p
    if e >= 0.0:
        tau, c, e_abs = tup, cup, e
    else:
        tau, c, e_abs = tdn, cdn, -e
    lin = R * tau
    if e_abs <= lin:
        return u - e * c
    t1 = (e_abs - lin) / R            # time spent on the slew limit
    if t1 >= h:
        return p + R * h if e > 0.0 else p - R * h
    rest = lin * math.exp(-(h - t1) / tau)
    return u - rest if e > 0.0 else u + rest


def _make_rhs(P: SimParams):
    """Build rhs(th, om, zf, ze, Af, Fcf, Ae, Fce, tq0) -> (th', om', zf', ze') over hoisted constants."""
    mf, me = P.muscles
    j = P.joints[0]
    af, bf, _ = braid_coeffs(mf)
    ae, be, _ = braid_coeffs(me)
    thn = j.theta_n
    e0f, cf, rsf, kf = mf.eps0, mf.sign * mf.r / mf.L0, mf.sign * mf.r, mf.k
    kelf, klf, elf, idf, cvf = mf.k_el, mf.k_lock, mf.eps_lock, 1.0 / mf.delta, mf.c_v
    e0e, ce, rse, ke = me.eps0, me.sign * me.r / me.L0, me.sign * me.r, me.k
    kele, kle, ele, ide, cve = me.k_el, me.k_lock, me.eps_lock, 1.0 / me.delta, me.c_v
    kj, thr, bj, tauc, iws = j.k_j, j.theta_r, j.b_j, j.tau_c, 1.0 / j.omega_s
    gcg, phi0 = j.grav * j.c_g, j.phi0
    tmin, tmax, klim, blim, iramp = j.theta_min, j.theta_max, j.k_lim, j.b_lim, 1.0 / j.lim_ramp
    kx, thlo, thhi, ithx = j.k_x, j.theta_lo, j.theta_hi, 1.0 / j.theta_x
    iI = 1.0 / j.inertia
    cos, tanh, exp = math.cos, math.tanh, math.exp
    lo, hi = EPS_MIN, EPS_MAX

    def rhs(th, om, zf, ze, Af, Fcf, Ae, Fce, tq):
        # The two muscle blocks below are written out rather than shared through a helper on
        # purpose: this runs 400 times per control step (RK4, 100 substeps), and two extra
        # Python calls per evaluation would add to the 2 ms step budget for no change in maths.
        d = th - thn
        # flexor: strain, static force, Dahl element, tension
        eps = e0f + cf * d
        if eps < lo:
            eps = lo
        elif eps > hi:
            eps = hi
        x = 1.0 - kf * eps
        F = Af * (af * x * x - bf) - kelf * eps
        if eps < elf:
            F += klf * (elf - eps)
        v = rsf * om
        if F > 0.0:
            dzf = v * idf * (1.0 - zf) if v > 0.0 else v * idf * (1.0 + zf)
        else:
            dzf = 0.0
        T = F - Fcf * zf - cvf * v
        if T > 0.0:
            tq += rsf * T
        # extensor
        eps = e0e + ce * d
        if eps < lo:
            eps = lo
        elif eps > hi:
            eps = hi
        x = 1.0 - ke * eps
        F = Ae * (ae * x * x - be) - kele * eps
        if eps < ele:
            F += kle * (ele - eps)
        v = rse * om
        if F > 0.0:
            dze = v * ide * (1.0 - ze) if v > 0.0 else v * ide * (1.0 + ze)
        else:
            dze = 0.0
        T = F - Fce * ze - cve * v
        if T > 0.0:
            tq += rse * T
        # joint: passive spring, damping, friction, gravity, stops, end-range stiffening
        tq -= kj * (th - thr) + bj * om
        if tauc:
            tq -= tauc * tanh(om * iws)
        if gcg:
            tq += gcg * cos(th + phi0)
        if th > tmax:
            x = th - tmax
            r = x * iramp
            tq -= klim * x + blim * om * (r if r < 1.0 else 1.0)
        elif th < tmin:
            x = tmin - th
            r = x * iramp
            tq += klim * x - blim * om * (r if r < 1.0 else 1.0)
        if kx:
            tq -= kx * (exp((th - thhi) * ithx) - exp((thlo - th) * ithx))
        return om, tq * iI, dzf, dze

    return rhs


class MuscleSim:
    """Physics state and integrator of one joint with an antagonistic muscle pair.

    State: theta, omega (rad, rad/s), p (Pa, per muscle), z (per muscle), the command history
    for the pure delay, and the time t (s). `advance(u, period, sample_lag)` holds the
    command u (Pa, per muscle, already clipped and quantised) for one period.
    """

    def __init__(self, params: SimParams, process_rng: np.random.Generator | None = None,
                 check: bool = True):
        if check:
            check_params(params)
        self.params = params
        self.rng = process_rng if process_rng is not None else np.random.default_rng(0)
        self._rhs = _make_rhs(params)
        mf, me = params.muscles
        self._ka = tuple(braid_coeffs(m)[2] for m in params.muscles)
        # F_c = f_c0 + hk * A with A = eta pi r0^2 (p - P_th)_+, so hk = h (a - b)
        self._hk = tuple(m.h * (braid_coeffs(m)[0] - braid_coeffs(m)[1]) for m in params.muscles)
        self._delay = mf.t_delay
        if me.t_delay != mf.t_delay:
            raise NotImplementedError("both muscles must share one delay t_delay for now")
        self._cache: dict[float, tuple] = {}
        j = params.joints[0]
        self._fric = bool(j.fric_tau0 or j.fric_per_pa)
        self.reset()

    # ----------------------------------------------------------------------- bookkeeping
    def reset(self, theta: float | None = None) -> None:
        """Vent both muscles; settle at passive rest (or start at `theta` (rad) at rest).

        A sticking joint (fric_tau0 > 0) that has moved does not jump back to the middle of its rest band: it
        is vented for 3 s and stays where friction holds it, as a real finger does when the rig resets."""
        if theta is None and self._fric and hasattr(self, "th"):
            for _ in range(30):
                self.advance((0.0, 0.0), 0.1)
            th, s, z = self.th, self.s, list(self.z)
        else:
            th, s, z = (self.rest_angle() if theta is None else float(theta)), 0.0, [0.0, 0.0]
        self.th = th
        self.om = 0.0
        self.p = [0.0, 0.0]
        self.z = z
        self.s = s                                           # stiction element deflection (rad)
        self.t = 0.0
        self.substeps = 0                                    # RK4 substeps taken since reset
        self.hist: deque = deque([(0.0, 0.0)], maxlen=64)   # past commands, newest last
        self.tremor = (0.0, 0.0)

    def state(self) -> tuple[float, ...]:
        """(theta, omega, p_f, p_e, z_f, z_e) in SI units."""
        return (self.th, self.om, self.p[0], self.p[1], self.z[0], self.z[1])

    def tensions(self) -> tuple[float, float]:
        """Tendon tensions (N) at the current state."""
        out = []
        for i, m in enumerate(self.params.muscles):
            j = self.params.joints[0]
            eps = m.eps0 + m.sign * m.r * (self.th - j.theta_n) / m.L0
            v = m.sign * m.r * self.om
            f = static_force(m, eps, self.p[i]) - friction_force(m, self.p[i]) * self.z[i] - m.c_v * v
            out.append(max(f, 0.0))
        return out[0], out[1]

    # --------------------------------------------------------------------- integration
    def _consts(self, h: float) -> tuple:
        c = self._cache.get(h)
        if c is None:
            mf, me = self.params.muscles
            c = (math.exp(-h / mf.tau_up), math.exp(-h / mf.tau_dn),
                 math.exp(-h / me.tau_up), math.exp(-h / me.tau_dn))
            self._cache[h] = c
        return c

    def _target(self, i: int, u: float) -> float:
        m = self.params.muscles[i]
        if m.reg_gain or m.reg_bias:
            u = u * (1.0 + m.reg_gain) + m.reg_bias
        return min(max(u, 0.0), self.params.p_max)

    def _segment(self, dur: float, uf: float, ue: float) -> None:
        """Integrate `dur` seconds with delayed command (uf, ue) held."""
        if dur <= 0.0:
            return
        n = max(1, math.ceil(dur / self.params.dt - 1e-9))
        h = dur / n
        cuf, cdf, cue, cde = self._consts(h)
        mf, me = self.params.muscles
        tuf, tdf, Rf, tue, tde, Re = mf.tau_up, mf.tau_dn, mf.slew, me.tau_up, me.tau_dn, me.slew
        uf, ue = self._target(0, uf), self._target(1, ue)
        kaf, kae = self._ka
        hkf, hke = self._hk
        thf, the_ = mf.p_th, me.p_th
        fcf0, fce0 = mf.f_c0, me.f_c0
        rhs = self._rhs
        th, om = self.th, self.om
        pf, pe = self.p
        zf, ze = self.z
        h2, h6 = 0.5 * h, h / 6.0
        ta, tb = self.tremor
        tremor = ta != 0.0 or tb != 0.0
        w = 2.0 * math.pi * self.params.joints[0].tremor_hz
        t = self.t
        tq = 0.0
        fric = self._fric
        if fric:
            jp = self.params.joints[0]
            fk, fc, ft0, fpp, s_el = jp.fric_k, jp.fric_c, jp.fric_tau0, jp.fric_per_pa, self.s
        Af1 = kaf * (pf - thf) if pf > thf else 0.0
        Ae1 = kae * (pe - the_) if pe > the_ else 0.0
        for _ in range(n):
            pf1 = _lag(pf, uf, h, tuf, tdf, cuf, cdf, Rf) if pf != uf else pf
            pe1 = _lag(pe, ue, h, tue, tde, cue, cde, Re) if pe != ue else pe
            Af0, Ae0 = Af1, Ae1
            Af1 = kaf * (pf1 - thf) if pf1 > thf else 0.0
            Ae1 = kae * (pe1 - the_) if pe1 > the_ else 0.0
            Afm, Aem = 0.5 * (Af0 + Af1), 0.5 * (Ae0 + Ae1)
            if tremor:
                s = w * (t + h2)
                tq = ta * math.sin(s) + tb * math.cos(s)
            if fric:
                tqf = tq - fk * s_el
                th0 = th
                s_max0 = (ft0 + fpp * (pf + pe)) / fk - 1e-15
            if fric and (-s_max0 < s_el < s_max0 or s_el * om < 0.0):
                # stuck: the element is a spring-damper on the joint, inside the RK4 stages
                a1, b1, c1, d1 = rhs(th, om, zf, ze, Af0, fcf0 + hkf * Af0, Ae0, fce0 + hke * Ae0,
                                     tqf - fc * om)
                x, y = h2 * a1, om + h2 * b1
                a2, b2, c2, d2 = rhs(th + x, y, zf + h2 * c1, ze + h2 * d1,
                                     Afm, fcf0 + hkf * Afm, Aem, fce0 + hke * Aem, tqf - fk * x - fc * y)
                x, y = h2 * a2, om + h2 * b2
                a3, b3, c3, d3 = rhs(th + x, y, zf + h2 * c2, ze + h2 * d2,
                                     Afm, fcf0 + hkf * Afm, Aem, fce0 + hke * Aem, tqf - fk * x - fc * y)
                x, y = h * a3, om + h * b3
                a4, b4, c4, d4 = rhs(th + x, y, zf + h * c3, ze + h * d3,
                                     Af1, fcf0 + hkf * Af1, Ae1, fce0 + hke * Ae1, tqf - fk * x - fc * y)
            else:   # friction-free, or slipping: the element's torque is the held slip torque
                tqs = tqf if fric else tq
                a1, b1, c1, d1 = rhs(th, om, zf, ze, Af0, fcf0 + hkf * Af0, Ae0, fce0 + hke * Ae0, tqs)
                a2, b2, c2, d2 = rhs(th + h2 * a1, om + h2 * b1, zf + h2 * c1, ze + h2 * d1,
                                     Afm, fcf0 + hkf * Afm, Aem, fce0 + hke * Aem, tqs)
                a3, b3, c3, d3 = rhs(th + h2 * a2, om + h2 * b2, zf + h2 * c2, ze + h2 * d2,
                                     Afm, fcf0 + hkf * Afm, Aem, fce0 + hke * Aem, tqs)
                a4, b4, c4, d4 = rhs(th + h * a3, om + h * b3, zf + h * c3, ze + h * d3,
                                     Af1, fcf0 + hkf * Af1, Ae1, fce0 + hke * Ae1, tqs)
            th += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            om += h6 * (b1 + 2.0 * (b2 + b3) + b4)
            zf += h6 * (c1 + 2.0 * (c2 + c3) + c4)
            ze += h6 * (d1 + 2.0 * (d2 + d3) + d4)
            if zf > 1.0:
                zf = 1.0
            elif zf < -1.0:
                zf = -1.0
            if ze > 1.0:
                ze = 1.0
            elif ze < -1.0:
                ze = -1.0
            if fric:                    # the element follows the joint until it slips at +-s_max
                s_el += th - th0
                s_max = (ft0 + fpp * (pf1 + pe1)) / fk
                if s_el > s_max:
                    s_el = s_max
                elif s_el < -s_max:
                    s_el = -s_max
            pf, pe = pf1, pe1
            t += h
        if fric:
            self.s = s_el
        self.th, self.om = th, om
        self.p = [pf, pe]
        self.z = [zf, ze]
        self.t = t
        self.substeps += n

    def advance(self, u: tuple[float, float], period: float, sample_lag: float = 0.0) -> float:
        """Hold command u (Pa) for one period; return theta (rad) at t_end - sample_lag."""
        if not 0.0 <= sample_lag < period:
            raise ValueError(f"sensor latency {sample_lag} s must be in [0, period = {period} s)")
        self.hist.append((float(u[0]), float(u[1])))
        j = self.params.joints[0]
        if j.tremor_sigma > 0.0:
            a, b = self.rng.normal(0.0, j.tremor_sigma, size=2)
            self.tremor = (float(a), float(b))
        m0 = int(math.floor(self._delay / period + 1e-9))   # whole periods of delay
        d = self._delay - m0 * period                # switch instant inside the period
        d = 0.0 if d < 1e-12 else d
        hist = self.hist
        old = hist[-2 - m0] if len(hist) >= m0 + 2 else (0.0, 0.0)
        new = hist[-1 - m0] if len(hist) >= m0 + 1 else (0.0, 0.0)
        ts = period - sample_lag
        cuts = sorted({0.0, d, ts, period})
        sample = None
        for a, b in zip(cuts[:-1], cuts[1:]):
            cmd = old if b <= d + 1e-15 else new
            self._segment(b - a, cmd[0], cmd[1])
            if abs(b - ts) < 1e-15:
                sample = self.th
        return self.th if sample is None else sample

    # ---------------------------------------------------------------------- statics
    def static_torque(self, theta: float, pf: float, pe: float, tau_ext: float = 0.0) -> float:
        """Net static torque (N m) at theta (rad), pressures (Pa), omega = 0, z = 0, plus tau_ext."""
        P = self.params
        j = P.joints[0]
        tq = tau_ext
        for m, p in zip(P.muscles, (pf, pe)):
            eps = m.eps0 + m.sign * m.r * (theta - j.theta_n) / m.L0
            tq += m.sign * m.r * max(static_force(m, eps, p), 0.0)
        tq -= j.k_j * (theta - j.theta_r)
        tq += j.grav * j.c_g * math.cos(theta + j.phi0)
        if theta > j.theta_max:
            tq -= j.k_lim * (theta - j.theta_max)
        elif theta < j.theta_min:
            tq += j.k_lim * (j.theta_min - theta)
        if j.k_x:
            tq -= j.k_x * (math.exp((theta - j.theta_hi) / j.theta_x) - math.exp((j.theta_lo - theta) / j.theta_x))
        return tq

    def equilibrium(self, pf: float, pe: float, tau_ext: float = 0.0) -> float:
        """Static angle (rad) with pressures (Pa) and an external torque held, no hysteresis (z = 0)."""
        j = self.params.joints[0]
        lo, hi = j.theta_min - 60 * RAD, j.theta_max + 60 * RAD
        grid = np.linspace(lo, hi, 241)
        vals = [self.static_torque(float(x), pf, pe, tau_ext) for x in grid]
        k = next((i for i in range(1, len(grid)) if vals[i - 1] >= 0.0 >= vals[i]), None)
        if k is None:
            raise RuntimeError("no static equilibrium found in the joint range")
        a, b = float(grid[k - 1]), float(grid[k])
        for _ in range(60):
            mid = 0.5 * (a + b)
            if self.static_torque(mid, pf, pe, tau_ext) > 0.0:
                a = mid
            else:
                b = mid
        return 0.5 * (a + b)

    def rest_angle(self) -> float:
        """Passive rest (rad): both muscles vented."""
        return self.equilibrium(0.0, 0.0)

    def energy(self) -> float:
        """Mechanical energy (J) for vented muscles (p = 0, F_c0 = 0): kinetic + springs + gravity (+ stiction spring)."""
        P = self.params
        j = P.joints[0]
        th = self.th
        e = 0.5 * j.inertia * self.om ** 2 + 0.5 * j.k_j * (th - j.theta_r) ** 2
        if self._fric:
            e += 0.5 * j.fric_k * self.s ** 2           # stored in the stiction element
        e -= j.grav * j.c_g * math.sin(th + j.phi0)
        for m in P.muscles:
            eps = m.eps0 + m.sign * m.r * (th - j.theta_n) / m.L0
            e += m.L0 * _vented_potential(m, eps)
        for x in (th - j.theta_max, j.theta_min - th):
            if x > 0.0:
                e += 0.5 * j.k_lim * x * x
        if j.k_x:
            e += j.k_x * j.theta_x * (math.exp((th - j.theta_hi) / j.theta_x)
                                      + math.exp((j.theta_lo - th) / j.theta_x))
        return e


def _vented_potential(m, eps: float) -> float:
    """Integral over strain of the vented muscle's positive static force from eps up to 0."""
    def u(e):   # potential of F = -K_el e + K_lock (eps_lock - e)_+ for e <= 0
        val = 0.5 * m.k_el * e * e
        if e < m.eps_lock:
            val += 0.5 * m.k_lock * (m.eps_lock - e) ** 2
        return val
    if eps >= 0.0:
        return 0.0
    if eps >= EPS_MIN:
        return u(eps)
    f_clamp = static_force(m, EPS_MIN, 0.0)
    return u(EPS_MIN) + f_clamp * (EPS_MIN - eps)


# ------------------------------------------------------------------------------- sensors
class Sensors:
    """Rotary encoder (MANIP) or IMU glove (HUMAN) angle reading, and pressure readings."""

    def __init__(self, params: SimParams, rng: np.random.Generator, noise: bool = True):
        self.params = params
        self.rng = rng
        self.noise = bool(noise)
        self.bias = 0.0

    def reset(self) -> None:
        self.bias = 0.0

    def angle_deg(self, theta: float, period: float) -> float:
        """Measured angle (deg) from the (latency-delayed) true angle theta (rad)."""
        s = self.params.sensor
        th = theta / RAD
        n, nb = self.rng.normal(size=2)          # always two draws: the stream layout never changes
        if not self.noise:
            n = nb = 0.0
        if s.kind == "imu":
            j = self.params.joints[0]
            if j.c_g:
                a = math.exp(-period / s.bias_tau_s)
                self.bias = self.bias * a + s.bias_sigma_deg * math.sqrt(1.0 - a * a) * nb
            else:
                self.bias += s.bias_rw_deg * math.sqrt(period) * nb
            thn = j.theta_n / RAD
            y = thn + s.gain * (th - thn) + s.zero_deg + self.bias + s.noise_deg * n
            return round(y / s.quant_deg) * s.quant_deg if s.quant_deg > 0 else y
        q = s.quant_deg
        y = q * round((th + s.zero_deg) / q) if q > 0 else th + s.zero_deg
        return y + s.noise_deg * n

    def pressures_kpa(self, p: list[float]) -> np.ndarray:
        """Measured pressures (kPa), one per muscle."""
        s = self.params.sensor
        n = self.rng.normal(size=len(p))
        if not self.noise:
            n = np.zeros(len(p))
        q = s.p_quant_kpa
        out = np.empty(len(p))
        for i, pi in enumerate(p):
            off = s.p_offset_kpa[i] if i < len(s.p_offset_kpa) else 0.0
            y = pi / 1e3 + off + s.p_noise_kpa * float(n[i])
            out[i] = round(y / q) * q if q > 0 else y
        return out


__all__ = ["MuscleSim", "Sensors", "stability_bound", "safe_dt", "check_params", "static_force",
           "friction_force", "free_contraction"]
