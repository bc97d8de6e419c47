"""Modulated finite-set predictive torque control with MTPA, section 4.4 (eqs. (47)-(48)).

One period of the inner loop, as a pure SX function (:func:`ptc_function`):

1. **Delay compensation.**  The duty cycles computed at ``t_k`` take effect at
   ``t_{k+1}`` (computation delay).  From the currents measured at ``t_k`` and the
   voltage already loaded for ``[t_k, t_{k+1}]`` the rotor-frame model predicts the
   currents at ``t_{k+1}``.
2. **Seven predictions.**  From there, the currents at ``t_{k+2}`` for the zero vector
   and the six active vectors.  The model (RK4, constant speed over the two periods,
   stationary voltage rotated with the rotor at every stage) is affine in the voltage,
   so the prediction is ``i(v) = i_0 + M v`` with ``M`` its exact Jacobian.
3. **e_T e_d plane.**  Each prediction gives ``e_T = T_e* - T_e`` (eq. (47)) and the
   MTPA residual ``e_d = i_d + (L_d - L_q)/psi_m (i_d^2 - i_q^2)`` (eq. (48)); the six
   active predictions span a hexagon around the zero-vector prediction ``P_0``.  Where the
   vertex of eq. (48)'s parabola lies within the predicted currents (a strongly salient
   drive, :func:`mtpa_guard_needed`), ``e_d`` is reflected beyond it
   (:func:`guarded_mtpa_residual`), so that its only zero is the MTPA branch.
4. **Modulation.**  For each sector (triangle ``P_0, P_k, P_k+1``) the ray from ``P_0``
   towards the origin is written as ``a (P_k - P_0) + b (P_k+1 - P_0)``; the sector
   with ``a, b >= 0`` holds the ray.  The origin is inside the hexagon if ``a + b <= 1``
   and is reached; otherwise the ray is cut where it leaves the hexagon
   (``lambda = 1/(a+b)``).  The voltage is the same combination of the basic vectors:
   ``v = lambda (a V_k + b V_k+1)``, always inside the hexagon.  Both the target and
   the ray are invariant to a scaling of the axes, so ``e_T`` [Nm] and ``e_d`` [A]
   need no weights.  Where no sector holds the ray (one period's reach of a strongly
   salient drive folds the image: the torque constant ``psi_m + (L_d - L_q) i_d``
   changes sign within it), the voltage is the linearised deadbeat's,
   ``e(i_0) + J M v = 0``, scaled into the hexagon (sector 0); the zero vector there
   would hold the torque where it is, period after period.  On a drive where following
   MTPA slows the torque slew (``L_d > L_q``, :func:`torque_first_on`), a period whose ray
   does not reach the origin zeroes the torque error first (:func:`torque_first_voltage`),
   within the current disc; where the disc does not allow it, the current goes to the circle
   ``|i_s| = I_lim`` along the torque's gradient (the MTPA point at ``I_lim`` where that is
   radial).
5. **Current limit** (documented in ``docs/deployment.md``):

   * the torque reference is clipped to ``+-T_max``, the MTPA torque at ``I_lim``
     (``I_lim = I_max`` by default; then ``T_max = x0_hat``), so the MTPA target
     itself has ``|i_s| <= I_lim``;
   * along the way to the target (and under model error) the predicted current
     ``i(v) = i_0 + M v`` must stay in the disc ``|i_s| <= I_lim``: if the modulated
     voltage would take it outside, the target becomes the radial projection of that
     prediction onto the circle ``|i_s| = I_lim``, and the voltage
     ``M^-1 (i_target - i_0)`` is applied, scaled into the hexagon.  The current then
     slides along the circle towards the MTPA point at ``I_lim`` instead of leaving
     the disc; from inside the disc the result stays inside (a convex combination of
     ``i_0`` and a point on the circle), and a measured over-current (outside the disc
     already) is driven back towards the circle as fast as the voltage allows.

6. **Duty cycles.**  Centred space-vector modulation (min-max zero-sequence injection)
   of ``v`` at the measured dc-link voltage, clipped to ``[0, 1]``.

The hexagon the PTC may use is the inverter's scaled by ``hexagon_scale`` (default the
modulation margin 0.9 of section 5): the zero vectors then last at least ``(1 - 0.9) h``
around the sampling instants, and the scaled hexagon contains the disc of radius
``u_hat`` the SQTOC assumes.

Every input is clipped to a wide physical box first, so any finite input gives finite
outputs and duty cycles in ``[0, 1]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from tscontrol.models.drive import torque_expr
from tscontrol.models.inverter import hexagon_projection, inverter_voltage, svm_duty
from tscontrol.params import DrivePars, mtpa_slew_factor, mtpa_torque

PTC_INPUTS = ["i_dq", "omega_m", "theta_m", "duty_prev", "T_e_ref", "v_dc"]
PTC_OUTPUTS = [
    "duty", "v_ab", "T_e_pred", "i_dq_next", "T_e_next", "i_dq_pred",
    "e_T", "e_d", "sector", "lambda", "current_limited", "T_e_ref_lim",
]


@dataclass(frozen=True)
class PTCConfig:
    """Tuning of the PTC.

    Parameters
    ----------
    hexagon_scale : float or None
        Fraction of the inverter hexagon the PTC uses (default: ``modulation_margin``).
    I_lim_fraction : float
        Current limit as a fraction of ``I_max``.
    substeps : int
        RK4 steps per period in the predictions.
    mtpa_guard : bool
        The MTPA residual made monotone beyond the vertex of eq. (48)'s parabola where that
        vertex lies within the predicted currents (:func:`guarded_mtpa_residual`, a strongly
        salient drive; default on).  Off: eq. (48) as printed.  Table 1 is built without it
        either way (:func:`mtpa_guard_needed`).
    torque_first : bool or None
        In a period where the ray does not reach the origin (``lambda < 1``: the torque and
        the MTPA residual cannot both be zeroed), zero the torque error first and spend what
        is left of the hexagon on the MTPA residual (:func:`torque_first_voltage`); periods
        that reach the origin are the ray's either way.  ``None`` (default): on where
        following MTPA slows the torque slew below eq. (7)'s
        (:func:`tscontrol.params.mtpa_slew_factor` below 1 at ``I_lim``, ``L_d > L_q``), so
        that the inner loop makes the slew the SQTOC plans; off elsewhere (Table 1), where
        the ray is the paper's PTC.  The output ``lambda`` does not change with it (the ray's,
        or in a period without a sector the no-sector voltage's scale).
    """

    hexagon_scale: float | None = None
    I_lim_fraction: float = 1.0
    substeps: int = 1
    mtpa_guard: bool = True
    torque_first: bool | None = None


def _safe_den(den, tiny=1e-12):
    """``den`` moved away from zero to at least ``tiny`` in magnitude, keeping its sign (SX):
    ``copysign(fmax(|den|, tiny), den)`` (``-0`` gives ``-tiny``)."""
    return ca.copysign(ca.fmax(ca.fabs(den), tiny), den)


def rotor_angles(theta0, omega, step, count, cs0=None):
    """``(cos, sin)`` of ``theta0 + m omega step`` for ``m = 0 .. count-1`` (SX).

    One ``cos``/``sin`` pair of ``theta0`` (or the given ``cs0``) and one of the fixed step
    ``omega step``; the others by rotating with it (``count - 1`` complex products instead of
    as many ``cos``/``sin`` pairs; the same angles to a few ulps).
    """
    c, s = (ca.cos(theta0), ca.sin(theta0)) if cs0 is None else cs0
    cq, sq = ca.cos(omega * step), ca.sin(omega * step)
    out = [(c, s)]
    for _ in range(count - 1):
        c, s = c * cq - s * sq, s * cq + c * sq
        out.append((c, s))
    return out


def _elec_rhs(pars: DrivePars, omega):
    """Rotor-frame current ODE at constant speed; ``cs``: cos and sin of the rotor angle."""

    def f(cs, i, v_ab):
        c, s = cs
        v_d = c * v_ab[0] + s * v_ab[1]
        v_q = -s * v_ab[0] + c * v_ab[1]
        di_d = (v_d - pars.r_s * i[0] + omega * pars.L_q * i[1]) / pars.L_d
        di_q = (v_q - pars.r_s * i[1] - omega * (pars.L_d * i[0] + pars.psi_m)) / pars.L_q
        return ca.vertcat(di_d, di_q)

    return f


def predict_currents(pars: DrivePars, i0, omega, theta0, v_ab, h, n=1, angles=None):
    """RK4 prediction of the rotor-frame currents over ``h`` (constant speed and ``v_ab``).

    ``angles``: the ``2 n + 1`` (cos, sin) pairs of the rotor angle at the RK4 stages, every
    ``h / (2 n)`` from ``theta0`` (:func:`rotor_angles`, computed here if ``None``).
    """
    f = _elec_rhs(pars, omega)
    hs = h / n
    if angles is None:
        angles = rotor_angles(theta0, omega, hs / 2, 2 * n + 1)
    i = i0
    for j in range(n):
        a0, a1, a2 = angles[2 * j], angles[2 * j + 1], angles[2 * j + 2]
        k1 = f(a0, i, v_ab)
        k2 = f(a1, i + hs / 2 * k1, v_ab)
        k3 = f(a1, i + hs / 2 * k2, v_ab)
        k4 = f(a2, i + hs * k3, v_ab)
        i = i + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return i


@lru_cache(maxsize=32)
def _rk4_polynomials(pars: DrivePars, hs: float) -> dict:
    """One RK4 step ``hs`` of the rotor-frame current ODE at constant speed, ``i' = A i + c +
    D R(theta) v`` (:func:`_elec_rhs`: ``A = A_0 + omega A_1``, ``c = omega c_1``, ``D =
    diag(1/L_d, 1/L_q)``, ``R`` the Park rotation), as polynomials in ``omega`` (numpy, lists of
    coefficients of ``omega^k``):

    ``i_+ = Phi i + g + F_0 R(theta_0) v + F_1 R(theta_1) v + F_2 R(theta_2) v``, with the stage
    angles ``theta_0, theta_1, theta_2`` (start, middle, end), ``Phi = I + hs A + hs^2/2 A^2 +
    hs^3/6 A^3 + hs^4/24 A^4``, ``g = hs (I + hs/2 A + hs^2/6 A^2 + hs^3/24 A^3) c``, ``F_0 = hs/6
    (I + hs A + hs^2/2 A^2 + hs^3/4 A^3) D``, ``F_1 = hs/6 (4 I + 2 hs A + hs^2/2 A^2) D`` and
    ``F_2 = hs/6 D``: the same affine map as the four stages of :func:`predict_currents`
    (multiplied out; equal to rounding).  ``A_0`` is diagonal and ``A_1`` anti-diagonal, so the
    diagonal entries hold even powers of ``omega`` only and the others odd ones (exact zeros).
    """
    A0 = np.diag([-pars.r_s / pars.L_d, -pars.r_s / pars.L_q])
    A1 = np.array([[0.0, pars.L_q / pars.L_d], [-pars.L_d / pars.L_q, 0.0]])

    def mul(P, Q):
        out = [np.zeros((2, 2)) for _ in range(len(P) + len(Q) - 1)]
        for a, Pa in enumerate(P):
            for b, Qb in enumerate(Q):
                out[a + b] = out[a + b] + Pa @ Qb
        return out

    def comb(*terms):
        out = [np.zeros((2, 2)) for _ in range(max(len(q) for _, q in terms))]
        for c, q in terms:
            for k, qk in enumerate(q):
                out[k] = out[k] + c * qk
        return out

    eye, A = [np.eye(2)], [A0, A1]
    A2 = mul(A, A)
    A3 = mul(A2, A)
    A4 = mul(A3, A)
    D = np.diag([1.0 / pars.L_d, 1.0 / pars.L_q])
    c1 = np.array([0.0, -pars.psi_m / pars.L_q])
    Pg = comb((hs, eye), (hs**2 / 2, A), (hs**3 / 6, A2), (hs**4 / 24, A3))
    return {
        "Phi": comb((1.0, eye), (hs, A), (hs**2 / 2, A2), (hs**3 / 6, A3), (hs**4 / 24, A4)),
        "g": [np.zeros(2)] + [Pk @ c1 for Pk in Pg],
        "F0": [hs / 6 * Ek @ D for Ek in comb((1.0, eye), (hs, A), (hs**2 / 2, A2), (hs**3 / 4, A3))],
        "F1": [hs / 6 * Ek @ D for Ek in comb((4.0, eye), (2 * hs, A), (hs**2 / 2, A2))],
        "F2": np.diag(hs / 6 * D),
    }


def _poly(coefs, omega, w2):
    """``sum_k coefs[k] omega^k`` (SX) by Horner in ``w2 = omega^2`` over the even and the odd
    coefficients, exact zeros left out."""
    def horner(cs):
        out = None
        for c in reversed(cs):
            if out is None:
                out = None if c == 0.0 else ca.SX(float(c))
            else:
                out = out * w2 if c == 0.0 else out * w2 + float(c)
        return out

    even, odd = horner(list(coefs[0::2])), horner(list(coefs[1::2]))
    odd = None if odd is None else odd * omega
    if even is None:
        return ca.SX(0.0) if odd is None else odd
    return even if odd is None else even + odd


def rk4_coefficients(pars: DrivePars, omega, hs: float) -> dict:
    """The RK4 step of :func:`_rk4_polynomials` at the speed ``omega`` (SX): ``Phi`` and ``F0``,
    ``F1`` as 2x2 nested lists of SX, ``g`` a list of two SX, ``F2`` the constant diagonal."""
    P = _rk4_polynomials(pars, float(hs))
    w2 = omega * omega

    def mat(key):
        return [[_poly([C[i, j] for C in P[key]], omega, w2) for j in range(2)] for i in range(2)]

    return {"Phi": mat("Phi"), "g": [_poly([G[i] for G in P["g"]], omega, w2) for i in range(2)],
            "F0": mat("F0"), "F1": mat("F1"), "F2": P["F2"]}


def _input_matrix(rk, a0, a1, a2):
    """``F_0 R(theta_0) + F_1 R(theta_1) + F_2 R(theta_2)`` (2x2 nested list of SX) of one RK4
    step (:func:`rk4_coefficients`) with the ``(cos, sin)`` of its stage angles."""
    def fr(F, cs):  # F R(theta), R = [[c, s], [-s, c]]
        c, s = cs
        return [[F[i][0] * c - F[i][1] * s, F[i][0] * s + F[i][1] * c] for i in range(2)]

    d0, d1 = float(rk["F2"][0]), float(rk["F2"][1])
    c2, s2 = a2
    A, B = fr(rk["F0"], a0), fr(rk["F1"], a1)
    C = [[d0 * c2, d0 * s2], [(-d1) * s2, d1 * c2]]
    return [[(A[i][j] + B[i][j]) + C[i][j] for j in range(2)] for i in range(2)]


def affine_prediction(rk, i_start, angles, n: int):
    """The RK4 prediction over ``n`` steps as ``i(v) = i_0 + M v`` (SX): ``(i_0, M)`` with
    ``i_0`` (2,) and ``M`` (2x2 nested list), from :func:`rk4_coefficients` of the step and the
    ``2 n + 1`` rotor angles ``(cos, sin)`` of the stages (:func:`rotor_angles`).  The same map
    as :func:`predict_currents` to rounding."""
    Phi, g = rk["Phi"], rk["g"]
    i = [i_start[0], i_start[1]]
    M = None
    for j in range(n):
        i = [(Phi[r][0] * i[0] + Phi[r][1] * i[1]) + g[r] for r in range(2)]
        Mj = _input_matrix(rk, angles[2 * j], angles[2 * j + 1], angles[2 * j + 2])
        M = Mj if M is None else [[(Phi[r][0] * M[0][c] + Phi[r][1] * M[1][c]) + Mj[r][c] for c in range(2)]
                                  for r in range(2)]
    return i, M


def mtpa_residual(pars: DrivePars, i_d, i_q):
    """``e_d`` of eq. (48): zero on the MTPA curve."""
    return i_d + (pars.L_d - pars.L_q) / pars.psi_m * (i_d**2 - i_q**2)


def mtpa_vertex(pars: DrivePars) -> float:
    """[A] The ``i_d`` of the vertex of eq. (48)'s parabola, ``-psi_m/(2 (L_d - L_q))`` (``inf`` for
    ``L_d = L_q``).

    ``e_d = i_d + kap (i_d^2 - i_q^2)``, ``kap = (L_d - L_q)/psi_m``, is zero on two branches:
    MTPA, on the side of the vertex where ``de_d/di_d = 1 + 2 kap i_d > 0``, and a second one
    beyond it, near ``i_d = -1/kap = psi_m/(L_q - L_d)``, where the torque constant ``psi_m +
    (L_d - L_q) i_d`` of eq. (2) vanishes.  On a strongly salient drive (``|L_d - L_q|`` large
    against ``psi_m``) the vertex lies within the currents the PTC predicts, and driving ``e_d``
    to zero can take the current onto that second branch, where the torque no longer follows
    its reference (drive 104 of ``benchmarks/bench_drives.py``: ``L_d/L_q = 0.19``, vertex at
    2.3 A, ``I_max`` 9.3 A; the torque stuck 15 half-widths of its band from its reference).
    :func:`guarded_mtpa_residual` removes it.
    """
    kap = (pars.L_d - pars.L_q) / pars.psi_m
    return math.inf if kap == 0 else -1.0 / (2.0 * kap)


def mtpa_guard_needed(pars: DrivePars, cfg: "PTCConfig") -> bool:
    """Whether the PTC is built with :func:`guarded_mtpa_residual`: ``cfg.mtpa_guard`` and the
    vertex of eq. (48) (:func:`mtpa_vertex`) within twice the currents the PTC can predict,
    ``I_lim + current_reach``; elsewhere (Table 1: vertex 41.9 A, ``I_max`` 15 A) the guard would
    never act and the PTC is built without it."""
    return cfg.mtpa_guard and ray_can_miss(pars, cfg)


def ray_can_miss(pars: DrivePars, cfg: "PTCConfig") -> bool:
    """Whether the e-plane image of one period's hexagon can fold so that no sector holds the ray:
    the vertex of eq. (48) (:func:`mtpa_vertex`; the torque constant's zero lies twice as far)
    within twice the currents the PTC can predict, ``I_lim + current_reach``, as for
    :func:`mtpa_guard_needed`.  Elsewhere the errors are nearly affine over the hexagon, its image
    surrounds the zero-vector prediction, and the PTC is built without the no-sector voltage
    (Table 1: no sector missed on 20,000 random inputs, ``tests/test_ptc.py``)."""
    reach = cfg.I_lim_fraction * pars.I_max + current_reach(pars, cfg)
    return abs(mtpa_vertex(pars)) < 2.0 * reach


def guarded_mtpa_residual(pars: DrivePars, e_d, i_d, i_q):
    """``e_d`` (:func:`mtpa_residual` at ``(i_d, i_q)``) made monotone in ``i_d``: beyond the
    parabola's vertex (:func:`mtpa_vertex`, ``1 + 2 kap i_d < 0``) it is reflected about the
    vertex's value, ``2 e_d(vertex) - e_d``, with ``e_d(vertex) = -1/(4 kap) - kap i_q^2``.  The
    same value and slope (zero) at the vertex; one zero, the MTPA branch; unchanged on the MTPA
    side (SX)."""
    kap = (pars.L_d - pars.L_q) / pars.psi_m
    e_v = -1.0 / (4.0 * kap) - kap * i_q * i_q
    return ca.if_else(1.0 + (2.0 * kap) * i_d >= 0.0, e_d, 2.0 * e_v - e_d)


def torque_first_on(pars: DrivePars, cfg: PTCConfig) -> bool:
    """Whether the PTC is built torque-first (``cfg.torque_first``; ``None``: where
    :func:`tscontrol.params.mtpa_slew_factor` at ``I_lim`` is below 1)."""
    if cfg.torque_first is not None:
        return bool(cfg.torque_first)
    return mtpa_slew_factor(pars.replace(I_max=cfg.I_lim_fraction * pars.I_max)) < 1.0


#: Unit normals of the hexagon's three pairs of edges (30, 150 and 90 degrees), as in
#: :func:`tscontrol.models.inverter.hexagon_projection`.
_EDGE_NORMALS = ((math.sqrt(3.0) / 2.0, 0.5), (-math.sqrt(3.0) / 2.0, 0.5), (0.0, 1.0))


def torque_first_voltage(A, P0, r_in, w, disc=None):
    """The voltage that zeroes the linearised torque error first (SX, ``(v, ok)``).

    ``e(v) = P0 + A v`` is the linearised ``(e_T, e_d)`` at ``t_{k+2}`` (``A = J M``).  On the
    line ``e_T(v) = 0`` the point with ``e_d = 0``, clipped to the chord that the hexagon of
    inner radius ``r_in`` cuts from the line (and, with ``disc = (i0, M, I_lim)``, the chord
    whose predicted current ``i0 + M v`` stays in ``|i| <= I_lim``); where the line misses the
    hexagon (the torque reference is beyond one period's reach), the vertex (radius ``w``) that
    moves the torque furthest towards it.  ``ok``: the voltage returned is one of these and, with
    ``disc``, its current stays in the disc (else the caller keeps its own voltage: near the
    current limit the torque reached off MTPA is the lesser one).
    """
    a0, a1 = A[0], A[1]
    n2 = _safe_den(a0[0] * a0[0] + a0[1] * a0[1], 1e-300)
    vp = (-P0[0] * a0[0] / n2, -P0[0] * a0[1] / n2)  # the least voltage with e_T = 0
    dn = (-a0[1], a0[0])  # along the line (length |a0|)
    slope = a1[0] * dn[0] + a1[1] * dn[1]
    t_star = -(P0[1] + a1[0] * vp[0] + a1[1] * vp[1]) / _safe_den(slope, 1e-300)
    lo, hi = None, None
    for nx, ny in _EDGE_NORMALS:  # |n . (vp + t dn)| <= r_in
        c = nx * vp[0] + ny * vp[1]
        d = _safe_den(nx * dn[0] + ny * dn[1], 1e-300)
        t1, t2 = (-r_in - c) / d, (r_in - c) / d
        lo_k, hi_k = ca.fmin(t1, t2), ca.fmax(t1, t2)
        lo = lo_k if lo is None else ca.fmax(lo, lo_k)
        hi = hi_k if hi is None else ca.fmin(hi, hi_k)
    reached = lo <= hi
    ok = reached
    # beyond reach: the vertex V_k = w (cos k pi/3, sin k pi/3) with the most torque towards the
    # reference, i.e. the least sgn(e_T) a0 . V_k (V_{k+3} = -V_k)
    sg = ca.sign(P0[0])
    best_g, best_v = None, None
    for k in range(6):
        vx, vy = w * math.cos(k * math.pi / 3.0), w * math.sin(k * math.pi / 3.0)
        g = sg * (a0[0] * vx + a0[1] * vy)
        if best_g is None:
            best_g, best_v = g, ca.vertcat(vx, vy)
        else:
            better = g < best_g
            best_v = ca.if_else(better, ca.vertcat(vx, vy), best_v)
            best_g = ca.fmin(g, best_g)
    if disc is not None:  # |c0 + t c1| <= I_lim on the line: a t^2 + 2 b t + c <= 0
        i0, M, I_lim = disc
        c0 = i0 + M @ ca.vertcat(vp[0], vp[1])
        c1 = M @ ca.vertcat(dn[0], dn[1])
        qa = _safe_den(ca.sumsqr(c1), 1e-300)
        qb = ca.dot(c0, c1)
        qd = qb * qb - qa * (ca.sumsqr(c0) - I_lim * I_lim)
        root = ca.sqrt(ca.fmax(qd, 0.0))
        lo = ca.fmax(lo, (-qb - root) / qa)
        hi = ca.fmin(hi, (-qb + root) / qa)
        i_v = i0 + M @ best_v
        ok = ca.if_else(reached, ca.logic_and(qd >= 0.0, lo <= hi), ca.sumsqr(i_v) <= I_lim * I_lim)
    t = ca.fmin(ca.fmax(t_star, lo), hi)
    v_line = ca.vertcat(vp[0] + t * dn[0], vp[1] + t * dn[1])
    return ca.if_else(reached, v_line, best_v), ok


def hexagon_scale(pars: DrivePars, cfg: PTCConfig) -> float:
    """The fraction of the inverter hexagon the PTC uses: ``cfg.hexagon_scale``, else ``modulation_margin``."""
    return pars.modulation_margin if cfg.hexagon_scale is None else float(cfg.hexagon_scale)


def current_reach(pars: DrivePars, config: PTCConfig | None = None) -> float:
    """[A] How far one period's voltage at a vertex of the PTC's hexagon moves the current along
    the axis of the smaller inductance: ``2/3 scale v_dc h / min(L_d, L_q)`` (resistance and
    back-EMF left out)."""
    cfg = config or PTCConfig()
    return 2.0 / 3.0 * hexagon_scale(pars, cfg) * pars.v_dc * pars.h / min(pars.L_d, pars.L_q)


def _solve2(m00, m01, m10, m11, b0, b1):
    """``x`` with ``[[m00, m01], [m10, m11]] x = b`` (SX, Cramer's rule, the determinant kept off zero)."""
    det = _safe_den(m00 * m11 - m01 * m10)
    return ca.vertcat((m11 * b0 - m01 * b1) / det, (-m10 * b0 + m00 * b1) / det)


def voltage_towards(M, di, v_dc, scale):
    """The voltage ``M^-1 di`` that moves the predicted current ``i0 + M v`` by ``di`` [A] (SX),
    scaled into the hexagon (:func:`scale_into_hexagon`): the current limit's voltage, and
    torque-first's beyond the disc."""
    return scale_into_hexagon(_solve2(M[0, 0], M[0, 1], M[1, 0], M[1, 1], di[0], di[1]), v_dc, scale)


def scale_into_hexagon(v, v_dc, scale):
    """Scale ``v`` towards the origin until it lies in the hexagon of inner radius ``scale v_dc/sqrt(3)``."""
    proj = hexagon_projection(v, 0.0)
    r_in = scale * v_dc / np.sqrt(3.0)
    k = ca.fmin(1.0, r_in / ca.fmax(proj, 1e-12))  # proj >= 0
    return k * v


def ptc_expressions(pars: DrivePars, cfg: PTCConfig, i_dq, omega_m, theta_m, duty_prev, T_e_ref, v_dc,
                    i_next=None, cs_theta=None, angles2=None, v_dc_boxed: bool = False, rk=None):
    """The PTC as SX expressions (dict of the outputs of :func:`ptc_function`).

    ``i_next`` (2,): the delay compensation's currents at ``t_{k+1}`` (output
    ``i_dq_next``) when the caller has them already from the same inputs (the controller
    computes them once, in its prediction stage); ``None`` computes them here.
    ``cs_theta``: ``(cos, sin)`` of ``theta_m`` if the caller has them (the controller's
    Park transformation); the rotor angles of both predictions are rotations of it by the
    fixed step ``omega_m h / (2 n)`` (:func:`rotor_angles`).  ``angles2``: the ``2 n + 1`` pairs
    of the second prediction (from ``t_{k+1}``) if the caller has them from a call with the
    same ``theta_m``, ``omega_m`` and ``cs_theta`` (the dict's ``"angles2"``, not an output of
    :func:`ptc_function`); the controller's PTC reuses those of its delay compensation.
    ``rk``: the RK4 step of a call with the same ``omega_m`` (the dict's ``"rk"``,
    :func:`rk4_coefficients`; with ``i_next``), reused by the controller's PTC.
    ``v_dc_boxed``: ``v_dc`` is in ``[1, 1e5]`` already (the controller's checks box it so),
    and the PTC's own box of it, which would change nothing, is left out.
    """
    h = pars.h
    scale = hexagon_scale(pars, cfg)
    I_lim = cfg.I_lim_fraction * pars.I_max
    T_max = mtpa_torque(pars, I_lim)
    n = int(cfg.substeps)

    # wide physical box: any finite input stays finite inside
    i_dq = ca.fmin(ca.fmax(i_dq, -100.0 * pars.I_max), 100.0 * pars.I_max)
    omega_m = ca.fmin(ca.fmax(omega_m, -1e5), 1e5)
    theta_m = ca.fmin(ca.fmax(theta_m, -1e6), 1e6)
    duty_prev = ca.fmin(ca.fmax(duty_prev, 0.0), 1.0)
    v_dc = v_dc if v_dc_boxed else ca.fmin(ca.fmax(v_dc, 1.0), 1e5)
    T_ref = ca.fmin(ca.fmax(T_e_ref, -T_max), T_max)

    # 1. delay compensation: currents at t_{k+1} under the voltage already loaded
    if angles2 is None:
        angles = rotor_angles(theta_m, omega_m, h / n / 2, 4 * n + 1, cs_theta)
        angles2 = angles[2 * n:]
    elif i_next is None:
        raise ValueError("ptc_expressions: angles2 needs i_next")
    # the RK4 step at the (constant) speed as an affine map, the same for both predictions
    if rk is None:
        rk = rk4_coefficients(pars, omega_m, h / n)
    elif i_next is None:
        raise ValueError("ptc_expressions: rk needs i_next")
    if i_next is None:
        v_prev = inverter_voltage(duty_prev, v_dc)
        ip, Mp = affine_prediction(rk, i_dq, angles[: 2 * n + 1], n)
        i1 = ca.vertcat(*[ip[r] + (Mp[r][0] * v_prev[0] + Mp[r][1] * v_prev[1]) for r in range(2)])
    else:
        i1 = i_next
    T_e1 = torque_expr(pars, i1[0], i1[1])

    # 2. affine prediction to t_{k+2}: i(v) = i0 + M v (M: the rotations by the stage angles
    # times matrices of the speed alone, rk4_coefficients)
    i0, Ml = affine_prediction(rk, i1, angles2, n)
    i0 = ca.vertcat(*i0)
    M = ca.vertcat(ca.horzcat(*Ml[0]), ca.horzcat(*Ml[1]))

    guard = mtpa_guard_needed(pars, cfg)

    def e_point(i):
        e_d = mtpa_residual(pars, i[0], i[1])
        if guard:
            e_d = guarded_mtpa_residual(pars, e_d, i[0], i[1])
        return ca.vertcat(T_ref - torque_expr(pars, i[0], i[1]), e_d)

    P0 = e_point(i0)
    e_d0 = mtpa_residual(pars, i0[0], i0[1])  # unguarded, for the edges below
    D = -P0
    # the six predictions i0 + M V_k: the vertices are V_k = w (cos k pi/3, sin k pi/3) with
    # w = 2/3 scale v_dc, so V_{k+3} = -V_k and V_2 = V_1 - V_0: two products M V_k, and the
    # edges U_k = e(i0 + M V_k) - e(i0) = +-L(M V_k) + Q(M V_k), with L the part of e linear
    # in the step and Q its quadratic part (eqs. (2), (47), (48))
    w = (2.0 / 3.0 * scale) * v_dc
    M0, M1 = M[:, 0], M[:, 1]
    m0 = w * M0
    m1 = (0.5 * w) * M0 + ((math.sqrt(3.0) / 2.0) * w) * M1
    m2 = m1 - m0
    kT = 1.5 * pars.p
    dL = pars.L_d - pars.L_q
    kap = (pars.L_d - pars.L_q) / pars.psi_m
    aT = kT * pars.psi_m + (kT * dL) * i0[0]  # dT = aT dq + bT dd + kT dL dd dq
    bT = (kT * dL) * i0[1]
    ad = 1.0 + (2.0 * kap) * i0[0]  # de_d = ad dd - bd dq + kap (dd^2 - dq^2)
    bd = (2.0 * kap) * i0[1]
    U = [None] * 6
    for j, m in enumerate((m0, m1, m2)):
        LT = aT * m[1] + bT * m[0]
        QTn = (-kT * dL) * (m[0] * m[1])
        Ld = ad * m[0] - bd * m[1]
        Qd = kap * (m[0] * m[0] - m[1] * m[1])
        U[j] = (QTn - LT, Qd + Ld)  # e_T = T_ref - T_e: its edge is -dT
        U[j + 3] = (QTn + LT, Qd - Ld)
    if guard:  # the edges of the guarded residual: its values at the vertices minus P0's
        for j, m in enumerate((m0, m1, m2)):
            for k, sg in ((j, 1.0), (j + 3, -1.0)):
                e_k = guarded_mtpa_residual(pars, e_d0 + U[k][1], i0[0] + sg * m[0], i0[1] + sg * m[1])
                U[k] = (U[k][0], e_k - P0[1])

    # 3.-4. sector search along the ray P0 -> origin: sector k (triangle P0, P_k, P_k+1) holds
    # the ray if a, b >= -1e-9 in D = a U_k + b U_k+1; the first such sector is taken.  The
    # cross products D x U_k are shared by neighbouring sectors (b's numerator U_k x D is
    # -(D x U_k)); only the selected sector's a, b form the voltage.
    C = [D[0] * u[1] - D[1] * u[0] for u in U]
    found = None
    wa, wb, sector = [], [], None
    for k in range(6):
        u, v_ = U[k], U[(k + 1) % 6]
        den = _safe_den(u[0] * v_[1] - u[1] * v_[0])
        a = C[(k + 1) % 6] / den
        b = (-C[k]) / den
        valid = ca.logic_and(a >= -1e-9, b >= -1e-9)
        sel = valid if found is None else ca.logic_and(valid, ca.logic_not(found))
        found = valid if found is None else ca.logic_or(found, valid)
        wa.append(ca.if_else(sel, a, 0.0))
        wb.append(ca.if_else(sel, b, 0.0))
        sk = ca.if_else(sel, float(k + 1), 0.0)
        sector = sk if sector is None else sector + sk
    # the weight of vertex j: a of sector j or b of sector j-1, at least 0 (one sector is
    # selected, so one of the two terms is 0: the same as clamping a and b before the selection)
    W = [ca.fmax(wa[j] + wb[(j - 1) % 6], 0.0) for j in range(6)]
    s_ab = (W[0] + W[1]) + (W[2] + W[3]) + (W[4] + W[5])
    lam = 1.0 / ca.fmax(1.0, s_ab)
    lw = lam * w
    v_mod = ca.vertcat(lw * ((W[0] - W[3]) + 0.5 * ((W[1] - W[2]) + (W[5] - W[4]))),
                       lw * ((math.sqrt(3.0) / 2.0) * ((W[1] + W[2]) - (W[4] + W[5]))))
    # no sector holds the ray: one period's reach folds the e-plane image of the hexagon (the
    # torque constant psi_m + (L_d - L_q) i_d changes sign within it, or the guarded residual's
    # reflection), so the sectors leave a gap.  Then the voltage of the linearised deadbeat,
    # e(i0) + J M v = 0 with J the Jacobian of (e_T, e_d) at i0, scaled into the hexagon (its
    # scale is the reported lambda); the zero vector would hold the torque where it is.
    # (where the image cannot fold, ray_can_miss, the PTC is built without it)
    v_sel, lam_out = v_mod, ca.if_else(found, lam, 0.0)
    miss, first = ray_can_miss(pars, cfg), torque_first_on(pars, cfg)
    if miss or first:
        gd = ca.if_else(ad >= 0.0, ad, -ad) if guard else ad  # de_d/di_d (guarded: reflected beyond the vertex)
        A = [[-(bT * M[0, 0] + aT * M[1, 0]), -(bT * M[0, 1] + aT * M[1, 1])],
             [gd * M[0, 0] - bd * M[1, 0], gd * M[0, 1] - bd * M[1, 1]]]
    r_in = scale * v_dc / math.sqrt(3.0)  # the PTC's hexagon's inner radius
    if miss:
        v_lin = _solve2(A[0][0], A[0][1], A[1][0], A[1][1], -P0[0], -P0[1])
        k_lin = ca.fmin(1.0, r_in / hexagon_projection(v_lin, 1e-12))
        v_sel, lam_out = ca.if_else(found, v_mod, k_lin * v_lin), ca.if_else(found, lam, k_lin)
    if first:  # the origin out of reach: the torque error first, where its current stays in the disc
        v_tf, ok = torque_first_voltage(A, P0, r_in, w, disc=(i0, M, I_lim))
        # beyond the disc: towards the most torque on its circle, I_lim along the torque's gradient
        # at i0 (where the gradient is radial, the MTPA point at I_lim)
        gT = ca.vertcat(bT, aT) * ca.sign(P0[0])
        i_gr = I_lim * gT / ca.fmax(ca.norm_2(gT), 1e-12)
        v_gr = voltage_towards(M, i_gr - i0, v_dc, scale)
        v_beyond = ca.if_else(P0[0] != 0.0, v_gr, v_sel)  # no torque error: no gradient to follow
        v_sel = ca.if_else(ca.logic_and(found, s_ab <= 1.0), v_mod, ca.if_else(ok, v_tf, v_beyond))

    # 5. current limit: a predicted current outside the disc is replaced by its radial
    # projection onto the circle |i_s| = I_lim, reached (or approached) with the voltage
    # M^-1 (i_target - i0) scaled into the hexagon.
    i_cand = i0 + M @ v_sel
    n_cand = ca.sqrt(ca.sumsqr(i_cand))
    over = n_cand > I_lim
    i_target = i_cand * ca.fmin(1.0, I_lim / ca.fmax(n_cand, 1e-12))  # n_cand >= 0
    v_back = voltage_towards(M, i_target - i0, v_dc, scale)
    v = ca.if_else(over, v_back, v_sel)
    limited = over  # 0 or 1

    i_pred = i0 + M @ v
    duty = svm_duty(v, v_dc)
    e_fin = e_point(i_pred)
    return dict(
        duty=duty,
        v_ab=v,
        T_e_pred=torque_expr(pars, i_pred[0], i_pred[1]),
        i_dq_next=i1,
        T_e_next=T_e1,
        i_dq_pred=i_pred,
        e_T=e_fin[0],
        e_d=e_fin[1],
        sector=sector,
        **{"lambda": lam_out},
        current_limited=limited,
        T_e_ref_lim=T_ref,
        angles2=angles2,
        rk=rk,
    )


@lru_cache(maxsize=32)
def _ptc_function(pars: DrivePars, cfg: PTCConfig) -> ca.Function:
    i_dq = ca.SX.sym("i_dq", 2)
    omega_m = ca.SX.sym("omega_m")
    theta_m = ca.SX.sym("theta_m")
    duty_prev = ca.SX.sym("duty_prev", 3)
    T_e_ref = ca.SX.sym("T_e_ref")
    v_dc = ca.SX.sym("v_dc")
    out = ptc_expressions(pars, cfg, i_dq, omega_m, theta_m, duty_prev, T_e_ref, v_dc)
    return ca.Function(
        "ptc",
        [i_dq, omega_m, theta_m, duty_prev, T_e_ref, v_dc],
        [out[k] for k in PTC_OUTPUTS],
        PTC_INPUTS,
        PTC_OUTPUTS,
    )


def ptc_function(pars: DrivePars, config: PTCConfig | None = None) -> ca.Function:
    """The modulated FS-PTC of section 4.4 as one CasADi SX Function ``"ptc"``.

    Inputs
    ------
    i_dq : (2,) measured rotor-frame currents at ``t_k`` [A]
    omega_m : motor speed [rad/s el.]
    theta_m : rotor angle at ``t_k`` [rad el.]
    duty_prev : (3,) duty cycles applied during ``[t_k, t_{k+1}]`` (computed one period ago)
    T_e_ref : torque reference for ``t_{k+2}`` [Nm]
    v_dc : measured dc-link voltage [V]

    Outputs
    -------
    duty : (3,) duty cycles in [0, 1] for ``[t_{k+1}, t_{k+2}]``
    v_ab : (2,) the commanded mean voltage [V]
    T_e_pred : predicted torque at ``t_{k+2}`` [Nm]
    i_dq_next, T_e_next : predicted currents / torque at ``t_{k+1}``
    i_dq_pred : predicted currents at ``t_{k+2}``
    e_T, e_d : eqs. (47)-(48) at the predicted ``t_{k+2}`` state
    sector : 1..6 (0: no sector found; then the linearised deadbeat voltage, scaled into
        the hexagon, is applied; on a drive where that cannot happen, :func:`ray_can_miss`,
        the zero vector)
    lambda : fraction of the way from the zero-vector prediction to the origin reached
        (1: target reached; sector 0: the scale of the linearised deadbeat voltage)
    current_limited : 1 when the current limit overrode the modulation, else 0
    T_e_ref_lim : the torque reference after the limit ``+-T_max``
    """
    return _ptc_function(pars, config or PTCConfig())


#: Torque references (fractions of ``x0_hat``) and rotor angles [rad el.] of :func:`torque_step_error`.
STEP_ERROR_REFERENCES = (-0.3, -0.1, -0.03, 0.03, 0.1, 0.3)
STEP_ERROR_ANGLES = tuple(k * math.pi / 12 for k in range(4))  # 0-45 deg: the hexagon repeats every 60


@lru_cache(maxsize=64)
def torque_step_error(pars: DrivePars, config: PTCConfig | None = None) -> float:
    """[Nm] The PTC's largest one-period torque error from rest where it reports the target reached.

    From standstill (``i_dq = 0``, ``omega_m = 0``, the duty cycles at 0.5) at the rotor angles
    :data:`STEP_ERROR_ANGLES`, for the torque references :data:`STEP_ERROR_REFERENCES` of
    ``x0_hat``: ``|T_e_pred - T_e*|`` over the calls with ``lambda = 1`` and no current limit,
    i.e. where the modulation says the origin of the ``e_T e_d`` plane is reached in one
    period (0 if there is none).  The modulation interpolates ``e_T`` and the MTPA residual
    ``e_d`` (quadratic in the currents, eqs. (47)-(48)) linearly between the predictions of the
    hexagon's vertices; where one period's voltage moves the current by much more than its
    range (a short period against a small inductance with a strong saliency) that
    interpolation misses the target, and this is by how much.  Table 1: 3.8e-5 of ``x0_hat``
    (0.002 of the torque band's half-width).
    """
    f = ptc_function(pars, config)
    x0_hat = pars.abstract.x0_hat
    worst = 0.0
    for theta in STEP_ERROR_ANGLES:
        for frac in STEP_ERROR_REFERENCES:
            o = f(i_dq=[0.0, 0.0], omega_m=0.0, theta_m=theta, duty_prev=[0.5, 0.5, 0.5],
                  T_e_ref=frac * x0_hat, v_dc=pars.v_dc)
            if float(o["lambda"]) >= 1.0 - 1e-12 and float(o["current_limited"]) == 0.0:
                worst = max(worst, abs(float(o["T_e_pred"]) - frac * x0_hat))
    return worst
