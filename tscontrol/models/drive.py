"""Full drive model, eqs. (1)-(3): PMSM with saliency and the two-mass shaft.

State order (both frames), SI units, electrical speeds and angles:

=====  =====================================  =====
index  alpha-beta frame (``f_ab``)             dq frame (``f_dq``)
=====  =====================================  =====
0      i_alpha [A]                             i_d [A]
1      i_beta [A]                              i_q [A]
2      omega_m [rad/s]                         omega_m
3      theta_m [rad]                           theta_m
4      T_s [Nm] (spring torque, eq. (3))       T_s
5      omega_l [rad/s]                         omega_l
=====  =====================================  =====

Inputs: stator voltage (``v_ab`` or ``v_dq``, [V]) and load torque ``T_l`` [Nm].
Shaft damping ``b_s`` (not in the paper, default 0) adds ``b_s/p (omega_m - omega_l)``
to the torque the shaft transmits; ``T_s`` stays the spring torque of eq. (3).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import math

import casadi as ca
import numpy as np

from tscontrol.params import DrivePars, electromagnetic_torque

X_LABELS_AB = ("i_alpha", "i_beta", "omega_m", "theta_m", "T_s", "omega_l")
X_LABELS_DQ = ("i_d", "i_q", "omega_m", "theta_m", "T_s", "omega_l")


@dataclass(frozen=True, eq=False)
class DriveModel:
    """Named CasADi Functions of the full drive (build with :func:`drive_model`).

    Attributes
    ----------
    f_ab : casadi.Function
        ``f_ab(x, v_ab, T_l) -> xdot``: eq. (1) in the stationary frame, with the
        position-dependent inductance ``L_s(theta_m) = T diag(L_d, L_q) T^-1``.
    f_dq : casadi.Function
        ``f_dq(x, v_dq, T_l) -> xdot``: the same drive in the rotor frame.
    torque : casadi.Function
        ``torque(i_dq) -> T_e``, eq. (2).
    ab_to_dq, dq_to_ab : casadi.Function
        ``(vector, theta) -> vector``: Park transformation ``T^-1`` and its inverse ``T``.
    L_s : casadi.Function
        ``L_s(theta) -> 2x2`` inductance matrix of eq. (1).
    state_ab_to_dq : casadi.Function
        ``x_ab -> x_dq`` (rotates the current, keeps the mechanical states).
    """

    pars: DrivePars
    f_ab: ca.Function
    f_dq: ca.Function
    torque: ca.Function
    ab_to_dq: ca.Function
    dq_to_ab: ca.Function
    L_s: ca.Function
    state_ab_to_dq: ca.Function


def rotation(theta):
    """``T(theta)`` of eq. (1)."""
    c, s = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))


def _cos_sin(theta):
    if isinstance(theta, (ca.SX, ca.MX, ca.DM)):
        return ca.cos(theta), ca.sin(theta)
    if isinstance(theta, np.ndarray):
        return np.cos(theta), np.sin(theta)
    return math.cos(theta), math.sin(theta)


def park(x_alpha, x_beta, theta):
    """Park transformation ``T(theta)^-1``: the rotor-frame components ``(x_d, x_q)`` of a
    stationary-frame vector at the electrical angle ``theta`` [rad el.] (SX, numpy or floats)."""
    c, s = _cos_sin(theta)
    return c * x_alpha + s * x_beta, -s * x_alpha + c * x_beta


def inverse_park(x_d, x_q, theta):
    """Inverse Park transformation ``T(theta)``: the stationary-frame components
    ``(x_alpha, x_beta)`` of a rotor-frame vector (SX, numpy or floats)."""
    c, s = _cos_sin(theta)
    return c * x_d - s * x_q, s * x_d + c * x_q


def torque_expr(pars: DrivePars, i_d, i_q):
    """Electromagnetic torque eq. (2) (see :func:`tscontrol.params.electromagnetic_torque`)."""
    return electromagnetic_torque(pars, i_d, i_q)


def mechanics_expr(pars: DrivePars, T_e, omega_m, T_s, omega_l, T_l):
    """Mechanical part of eq. (1): derivatives of (omega_m, theta_m, T_s, omega_l)."""
    T_sh = T_s + pars.b_s / pars.p * (omega_m - omega_l)
    return ca.vertcat(
        pars.p / pars.J_m * (T_e - T_sh),
        omega_m,
        pars.c / pars.p * (omega_m - omega_l),
        pars.p / pars.J_l * (T_sh - T_l),
    )


@lru_cache(maxsize=32)
def drive_model(pars: DrivePars) -> DriveModel:
    """Build the full drive model for ``pars`` (cached per parameter set)."""
    x = ca.SX.sym("x", 6)
    v = ca.SX.sym("v", 2)
    T_l = ca.SX.sym("T_l")
    theta = ca.SX.sym("theta")
    vec = ca.SX.sym("vec", 2)
    Jrot = ca.DM([[0.0, -1.0], [1.0, 0.0]])

    # --- alpha-beta frame, eq. (1)
    i_s = x[0:2]
    omega_m, theta_m, T_s, omega_l = x[2], x[3], x[4], x[5]
    Tm = rotation(theta_m)
    D = ca.diag(ca.vertcat(pars.L_d, pars.L_q))
    L = Tm @ D @ Tm.T
    dL = Jrot @ L - L @ Jrot  # dL_s/dtheta, since dT/dtheta = J T
    psi = Tm @ ca.vertcat(pars.psi_m, 0.0)
    di_s = ca.solve(L, v - pars.r_s * i_s - dL @ i_s * omega_m - Jrot @ psi * omega_m)
    i_dq = Tm.T @ i_s
    T_e = torque_expr(pars, i_dq[0], i_dq[1])
    xdot_ab = ca.vertcat(di_s, mechanics_expr(pars, T_e, omega_m, T_s, omega_l, T_l))
    f_ab = ca.Function("f_drive_ab", [x, v, T_l], [xdot_ab], ["x", "v_ab", "T_l"], ["xdot"])

    # --- dq frame
    i_d, i_q = x[0], x[1]
    di_d = (v[0] - pars.r_s * i_d + omega_m * pars.L_q * i_q) / pars.L_d
    di_q = (v[1] - pars.r_s * i_q - omega_m * (pars.L_d * i_d + pars.psi_m)) / pars.L_q
    T_e_dq = torque_expr(pars, i_d, i_q)
    xdot_dq = ca.vertcat(di_d, di_q, mechanics_expr(pars, T_e_dq, omega_m, T_s, omega_l, T_l))
    f_dq = ca.Function("f_drive_dq", [x, v, T_l], [xdot_dq], ["x", "v_dq", "T_l"], ["xdot"])

    i2 = ca.SX.sym("i_dq", 2)
    torque = ca.Function("torque", [i2], [torque_expr(pars, i2[0], i2[1])], ["i_dq"], ["T_e"])
    Rt = rotation(theta)
    ab_to_dq = ca.Function("ab_to_dq", [vec, theta], [Rt.T @ vec], ["v_ab", "theta"], ["v_dq"])
    dq_to_ab = ca.Function("dq_to_ab", [vec, theta], [Rt @ vec], ["v_dq", "theta"], ["v_ab"])
    L_s = ca.Function("L_s", [theta], [Rt @ D @ Rt.T], ["theta"], ["L_s"])
    state_ab_to_dq = ca.Function(
        "state_ab_to_dq", [x], [ca.vertcat(i_dq, x[2:])], ["x_ab"], ["x_dq"]
    )
    return DriveModel(
        pars=pars,
        f_ab=f_ab,
        f_dq=f_dq,
        torque=torque,
        ab_to_dq=ab_to_dq,
        dq_to_ab=dq_to_ab,
        L_s=L_s,
        state_ab_to_dq=state_ab_to_dq,
    )
