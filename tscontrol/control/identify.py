"""Commissioning identification: the drive's parameters from what the controller measures.

Beyond the paper.  The deployed controller settles a mismatched plant slowly (README,
"Robustness, measured"); with the parameters identified at commissioning it settles as on
the nominal plant.  Two pieces, both from signals a rig logs anyway:

* **mechanics** (``J_m, J_l, c``): the adaptive Kalman filter
  (``KalmanConfig(adapt=True)``, :mod:`tscontrol.control.kalman`) estimates the relative
  errors ``a = (a_Jm, a_Jl, a_c)`` on line during a sequence of torque steps;
  :func:`corrected_mechanics` turns them into parameters.  With encoder and currents only,
  these come in the units of the *model's* torque constant: a torque-constant error
  ``k = psi_true/psi_m`` gives ``J_m/k, J_l/k, c/k`` (the same motor-angle response);
* **electrical** (``L_d, L_q, r_s, psi_m``): :func:`electrical_least_squares` fits the
  rotor-frame voltage equations (eq. (1), electrical part) to the per-period log of
  measured currents, applied duty cycles and the filter's angle and speed, by linear least
  squares (``numpy.linalg.lstsq``, output-error form).  ``psi_m`` then also fixes the scale ``k`` of the
  mechanics (:func:`identified_pars`).

The simulated commissioning run is :func:`tscontrol.sim.commissioning.commission`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tscontrol.errors import InputError
from tscontrol.models.drive import park
from tscontrol.models.inverter import CLARKE
from tscontrol.params import DrivePars


def corrected_mechanics(pars: DrivePars, a) -> DrivePars:
    """``pars`` with ``J_m/(1+a_Jm)``, ``J_l/(1+a_Jl)``, ``c (1+a_c)`` (the filter's meaning
    of the relative errors ``a``, :data:`tscontrol.control.kalman.ADAPT_LABELS`)."""
    a = np.asarray(a, float).ravel()
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a <= -1):
        raise InputError(f"a must be three finite relative errors > -1, got {a!r}")
    return pars.replace(J_m=pars.J_m / (1 + a[0]), J_l=pars.J_l / (1 + a[1]), c=pars.c * (1 + a[2]))


@dataclass(frozen=True)
class ElectricalFit:
    """Result of :func:`electrical_least_squares`.

    Attributes
    ----------
    L_d, L_q : float  [H]
    r_s : float  [Ohm]
    psi_m : float  [Vs]
    residual_rms : float
        RMS of the fit's voltage residual [V].
    n : int
        Periods used.
    condition : float
        Condition number of the (column-scaled) regressor: above ~1e3 the run did not excite
        every parameter (e.g. no speed, no d-current).
    """

    L_d: float
    L_q: float
    r_s: float
    psi_m: float
    residual_rms: float
    n: int
    condition: float


def electrical_least_squares(h: float, i_abc, duty, v_dc, theta, omega, min_speed: float = 0.0) -> ElectricalFit:
    """Fit ``L_d, L_q, r_s, psi_m`` to a per-period log.

    Over period ``k`` (``[t_k, t_{k+1}]``, the angle taken at its middle), the rotor-frame
    voltage equations written for the current change (output-error form: the measurement
    noise is in the left side only, so it does not bias the fit, unlike the noise of a
    differentiated current used as a regressor)::

        (i_d[k+1]-i_d[k])/h = v_d/L_d - r_s/L_d i_d + L_q/L_d omega i_q
        (i_q[k+1]-i_q[k])/h = v_q/L_q - r_s/L_q i_q - L_d/L_q omega i_d - psi_m/L_q omega

    with ``i = (i[k] + i[k+1])/2`` on the right (its noise is uncorrelated with the
    difference's), each linear in its coefficients and solved by least squares; ``L_d``
    comes from the d equation, ``L_q``, ``r_s`` and ``psi_m`` from the q equation (the one
    the torque excites).

    Parameters
    ----------
    h : float
        Period [s].
    i_abc : (N, 3)
        Phase currents measured at ``t_k`` [A].
    duty : (N, 3)
        Duty cycles applied in ``[t_k, t_{k+1}]``.
    v_dc : (N,) or float
        dc link [V].
    theta, omega : (N,)
        Electrical rotor angle at ``t_k`` [rad] and speed [rad/s] (the Kalman filter's).
    min_speed : float
        Use only periods with ``|omega| >= min_speed`` [rad/s el.].
    """
    i_abc, duty = np.asarray(i_abc, float), np.asarray(duty, float)
    theta, omega = np.asarray(theta, float).ravel(), np.asarray(omega, float).ravel()
    N = len(theta)
    if i_abc.shape != (N, 3) or duty.shape != (N, 3) or omega.shape != (N,):
        raise InputError("i_abc and duty must be (N, 3), theta and omega (N,)")
    v_dc = np.broadcast_to(np.asarray(v_dc, float), (N,))
    if N < 10 or not (np.all(np.isfinite(i_abc)) and np.all(np.isfinite(duty)) and np.all(np.isfinite(theta))
                      and np.all(np.isfinite(omega)) and np.all(np.isfinite(v_dc))):
        raise InputError("the log needs at least 10 periods of finite values")
    i_ab = i_abc @ CLARKE.T * (2.0 / 3.0)
    v_ab = (duty @ CLARKE.T) * (2.0 / 3.0) * v_dc[:, None]

    i_dq = np.column_stack(park(i_ab[:, 0], i_ab[:, 1], theta))
    k = np.arange(N - 1)
    th_mid = theta[k] + 0.5 * h * omega[k]
    v = np.column_stack(park(v_ab[k, 0], v_ab[k, 1], th_mid))
    w = 0.5 * (omega[k] + omega[k + 1])
    di = (i_dq[k + 1] - i_dq[k]) / h
    im = 0.5 * (i_dq[k] + i_dq[k + 1])
    use = np.abs(w) >= min_speed
    if use.sum() < 8:
        raise InputError("too few periods above min_speed for the electrical fit")

    def fit(A, b):
        scale = np.linalg.norm(A, axis=0)
        scale[scale == 0] = 1.0
        x, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
        return x / scale, float(np.linalg.cond(A / scale)), b - A @ (x / scale)

    # d: coefficients (1/L_d, r_s/L_d, L_q/L_d)
    xd, cd, rd = fit(np.column_stack([v[use, 0], -im[use, 0], w[use] * im[use, 1]]), di[use, 0])
    # q: coefficients (1/L_q, r_s/L_q, L_d/L_q, psi_m/L_q)
    xq, cq, rq = fit(np.column_stack([v[use, 1], -im[use, 1], -w[use] * im[use, 0], -w[use]]), di[use, 1])
    L_d, L_q = 1.0 / xd[0], 1.0 / xq[0]
    res_v = np.concatenate([rd * L_d, rq * L_q])  # in volts
    return ElectricalFit(L_d=float(L_d), L_q=float(L_q), r_s=float(xq[1] * L_q), psi_m=float(xq[3] * L_q),
                         residual_rms=float(np.sqrt(np.mean(res_v**2))), n=int(use.sum()), condition=max(cd, cq))


def electrical_pars(pars: DrivePars, electrical: ElectricalFit) -> DrivePars:
    """``pars`` with ``L_d, L_q, r_s, psi_m`` from the fit; :class:`InputError` if any of
    them is not a positive finite number (a log that did not excite the drive)."""
    vals = dict(L_d=electrical.L_d, L_q=electrical.L_q, r_s=electrical.r_s, psi_m=electrical.psi_m)
    bad = [f"{n}={v:.4g}" for n, v in vals.items() if not (np.isfinite(v) and v > 0)]
    if bad:
        raise InputError("the electrical fit is not physical: " + ", ".join(bad))
    return pars.replace(**vals)


def identified_pars(pars: DrivePars, a, electrical: ElectricalFit | None = None) -> DrivePars:
    """The parameters to deploy: the mechanics from ``a`` (:func:`corrected_mechanics`) and,
    with an electrical fit, ``L_d, L_q, r_s, psi_m`` from it and the mechanics rescaled by
    ``k = psi_fit/psi_m`` (the filter measured them in the model's torque units)."""
    mech = corrected_mechanics(pars, a)
    if electrical is None:
        return mech
    mech = electrical_pars(mech, electrical)
    k = electrical.psi_m / pars.psi_m
    return mech.replace(J_m=mech.J_m * k, J_l=mech.J_l * k, c=mech.c * k)
