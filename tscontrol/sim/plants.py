"""Plant simulator of the full drive, eqs. (1)-(5), behind one interface.

Two inverter models share one interface, :class:`DrivePlant`:

* ``"avg"`` (``drive-avg``): the duty cycles give the period-mean voltage, eq. (5),
  held constant in the stationary frame over the period.
* ``"pwm"`` (``drive-pwm``): centre-aligned (symmetric triangular carrier) PWM.  Leg
  ``x`` is on during ``[(1-d_x) h/2, (1+d_x) h/2]``; the period splits into seven
  segments ``000 | max | max,mid | 111 | max,mid | max | 000``
  (leg names by the size of their duty cycle) and the drive ODE is
  integrated piecewise between the switching instants (fixed-step RK4 per segment).

The period boundaries ``t_k = k h`` are the centre of the ``000`` zero vector: that is
where currents and the encoder are sampled (section 5).  The plant is integrated in the
rotor frame with the stationary voltage rotated at every RK stage, which is the
alpha-beta model of eq. (1) with saliency written in rotor coordinates (the tests check
it against :func:`tscontrol.models.drive_model`).

Plant parameters are an *input* vector ``pp`` of the CasADi functions (see
:func:`plant_parameter_vector`), so one compiled closed loop serves any plant
(model-mismatch studies need no rebuild).

State ``x`` (6): ``i_d, i_q`` [A], ``omega_m`` [rad/s el.], ``theta_m`` [rad el., not
wrapped], ``T_s`` [Nm], ``omega_l`` [rad/s el.].
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace

import casadi as ca
import numpy as np

from tscontrol.errors import InputError
from tscontrol.models.drive import inverse_park, mechanics_expr, torque_expr
from tscontrol.models.inverter import CLARKE, inverter_voltage
from tscontrol.params import DrivePars, mtpa_currents_for_torque

#: Order of the plant parameter vector ``pp``.
PLANT_PAR_KEYS = ("p", "r_s", "psi_m", "L_d", "L_q", "J_m", "J_l", "c", "b_s")
X_LABELS = ("i_d", "i_q", "omega_m", "theta_m", "T_s", "omega_l")
INVERTERS = ("avg", "pwm")


@dataclass(frozen=True)
class PlantConfig:
    """Tuning of the plant simulator (not physics: that is :class:`DrivePars`).

    Parameters
    ----------
    inverter : {"avg", "pwm"}
        Average or switched centre-aligned PWM inverter model.
    substeps : int
        RK4 steps per period (average model) or per PWM segment (switched model).
    encoder_lines : int
        Encoder counts per mechanical revolution (default 4096); the angle is floored
        to a count (an incremental encoder with index).
    encoder_offset : float
        Electrical angle of the d axis when the encoder reads 0 [rad el.] (default 0: aligned).
    """

    inverter: str = "avg"
    substeps: int = 1
    encoder_lines: int = 4096
    encoder_offset: float = 0.0

    def __post_init__(self):
        if self.inverter not in INVERTERS:
            raise InputError(f"inverter must be one of {INVERTERS}, got {self.inverter!r}")
        if int(self.substeps) < 1:
            raise InputError(f"substeps must be >= 1, got {self.substeps!r}")
        if int(self.encoder_lines) < 4:
            raise InputError(f"encoder_lines must be >= 4, got {self.encoder_lines!r}")


def plant_parameter_vector(pars: DrivePars) -> np.ndarray:
    """The numeric plant parameter vector ``pp`` in the order of :data:`PLANT_PAR_KEYS`."""
    return np.array([float(getattr(pars, k)) for k in PLANT_PAR_KEYS])


def _sym_pars(pp):
    return SimpleNamespace(**{k: pp[i] for i, k in enumerate(PLANT_PAR_KEYS)})


def drive_rhs(P, x, v_ab, T_l):
    """Right-hand side of eq. (1) in rotor coordinates, stationary voltage ``v_ab``."""
    i_d, i_q, omega_m, theta_m = x[0], x[1], x[2], x[3]
    c, s = ca.cos(theta_m), ca.sin(theta_m)
    v_d = c * v_ab[0] + s * v_ab[1]
    v_q = -s * v_ab[0] + c * v_ab[1]
    di_d = (v_d - P.r_s * i_d + omega_m * P.L_q * i_q) / P.L_d
    di_q = (v_q - P.r_s * i_q - omega_m * (P.L_d * i_d + P.psi_m)) / P.L_q
    T_e = torque_expr(P, i_d, i_q)
    return ca.vertcat(di_d, di_q, mechanics_expr(P, T_e, omega_m, x[4], x[5], T_l))


def _rk4(f, x, dt, n):
    """``n`` classic RK4 steps of length ``dt/n`` of ``x' = f(x)`` (``dt`` may be symbolic)."""
    hs = dt / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + hs / 2 * k1)
        k3 = f(x + hs / 2 * k2)
        k4 = f(x + hs * k3)
        x = x + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _aug_rhs(P, v_ab, T_l):
    """ODE of the drive augmented with the integral of the stationary-frame current."""

    def f(z):
        x = z[:6]
        c, s = ca.cos(x[3]), ca.sin(x[3])
        i_ab = ca.vertcat(c * x[0] - s * x[1], s * x[0] + c * x[1])
        return ca.vertcat(drive_rhs(P, x, v_ab, T_l), i_ab)

    return f


def pwm_segments(duty, h):
    """Segments of one centre-aligned PWM period.

    Returns a list of ``(duration, s)`` with ``s`` the (3,) switching state (0/1 SX) of
    the legs in that segment; durations add up to ``h``.
    """
    da, db, dc = duty[0], duty[1], duty[2]
    d_max = ca.fmax(da, ca.fmax(db, dc))
    d_min = ca.fmin(da, ca.fmin(db, dc))
    d_mid = ca.fmax(ca.fmin(da, db), ca.fmin(ca.fmax(da, db), dc))  # exactly one of the three
    on_max = ca.vertcat(*[ca.ge(duty[j], d_max) for j in range(3)])
    on_mid = ca.vertcat(*[ca.ge(duty[j], d_mid) for j in range(3)])
    zero, one = ca.DM.zeros(3), ca.DM.ones(3)
    t1 = (1 - d_max) * h / 2
    t2 = (d_max - d_mid) * h / 2
    t3 = (d_mid - d_min) * h / 2
    t4 = d_min * h
    return [(t1, zero), (t2, on_max), (t3, on_mid), (t4, one), (t3, on_mid), (t2, on_max), (t1, zero)]


class DrivePlant:
    """The full drive with an inverter model: one interface for ``avg`` and ``pwm``.

    Attributes
    ----------
    step : casadi.Function
        ``step(x, duty, v_dc, T_l, pp) -> (x_next, i_ab_mean, i_s_peak)``: one period
        with the duty cycles ``duty`` (3) applied (they are the ones computed one period
        earlier: the caller holds the delay), dc-link ``v_dc`` [V] and load ``T_l`` [Nm]
        constant over the period.  ``i_ab_mean`` is the exact period mean of the
        stationary-frame current (integrated with the state); ``i_s_peak`` the largest
        ``|i_s|`` at the segment ends (the ripple extremes of the switched model).
    measure : casadi.Function
        ``measure(x, noise, pp) -> (i_abc, theta_enc)``: phase currents plus additive
        ``noise`` (3) [A], and the encoder's mechanical angle [rad] in ``[0, 2 pi)``
        floored to ``encoder_lines`` counts per revolution.
    pp : numpy.ndarray
        Parameter vector of ``pars``.
    """

    def __init__(self, pars: DrivePars, config: PlantConfig | None = None):
        self.pars = pars
        self.config = config or PlantConfig()
        self.pp = plant_parameter_vector(pars)
        self.step, self.measure = _plant_functions(pars.h, self.config)

    @property
    def kind(self) -> str:
        return "drive-" + self.config.inverter

    def initial_state(self, T_e=0.0, T_s=0.0, omega_l=0.0, omega_m=None, theta_m=0.0) -> np.ndarray:
        """Drive state with the currents at the MTPA point of torque ``T_e`` [Nm]."""
        i_d, i_q = mtpa_currents_for_torque(self.pars, T_e)
        om = omega_l if omega_m is None else omega_m
        return np.array([i_d, i_q, om, theta_m, T_s, omega_l], float)


@lru_cache(maxsize=16)
def _plant_functions(h: float, cfg: PlantConfig):
    x = ca.SX.sym("x", 6)
    duty = ca.SX.sym("duty", 3)
    v_dc = ca.SX.sym("v_dc")
    T_l = ca.SX.sym("T_l")
    pp = ca.SX.sym("pp", len(PLANT_PAR_KEYS))
    P = _sym_pars(pp)
    n = int(cfg.substeps)

    def i_norm(z):
        return ca.sqrt(z[0] ** 2 + z[1] ** 2)

    z = ca.vertcat(x, 0.0, 0.0)
    if cfg.inverter == "avg":
        v_ab = inverter_voltage(duty, v_dc)
        z = _rk4(_aug_rhs(P, v_ab, T_l), z, h, n)
        peak = ca.fmax(i_norm(x), i_norm(z))
    else:
        peak = i_norm(x)
        for dt, s in pwm_segments(duty, h):
            v_ab = inverter_voltage(s, v_dc)
            z = _rk4(_aug_rhs(P, v_ab, T_l), z, dt, n)
            peak = ca.fmax(peak, i_norm(z))
    step = ca.Function(
        f"plant_step_{cfg.inverter}",
        [x, duty, v_dc, T_l, pp],
        [z[:6], z[6:8] / h, peak],
        ["x", "duty", "v_dc", "T_l", "pp"],
        ["x_next", "i_ab_mean", "i_s_peak"],
    )

    noise = ca.SX.sym("noise", 3)
    i_ab = ca.vertcat(*inverse_park(x[0], x[1], x[3]))
    i_abc = ca.DM(CLARKE.T) @ i_ab + noise
    N = float(cfg.encoder_lines)
    theta_mech = (x[3] - float(cfg.encoder_offset)) / P.p
    counts = ca.floor(theta_mech * N / (2 * np.pi))
    counts = counts - N * ca.floor(counts / N)
    measure = ca.Function(
        "plant_measure",
        [x, noise, pp],
        [i_abc, counts * (2 * np.pi / N)],
        ["x", "noise", "pp"],
        ["i_abc", "theta_enc"],
    )
    return step, measure
