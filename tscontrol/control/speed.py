"""Speed loop: a PI for the load speed omega_l that outputs the T_s* reference (section 5).

Design by pole placement on the plant ``G(s) = 1/(J_l s)`` (from ``T_s`` to the
mechanical load speed); with electrical speeds ``omega_l' = p/J_l (T_s - T_l)`` and
``C(s) = K_p + K_i/s`` the closed loop has the characteristic polynomial
``s^2 + (p K_p/J_l) s + p K_i/J_l``, so for natural frequency ``omega_n`` and damping
``zeta``::

    K_p = 2 zeta omega_n J_l / p      [Nm/(rad/s el.)]
    K_i = omega_n^2 J_l / p           [Nm/rad el.]

The default ``f_n = 8.67 Hz`` (section 5: about 6 times below the resonance) and
``zeta = 1``.

Discrete form (forward-Euler integrator at ``h``) with

* **output limit** to the references the drive can hold with the estimated load
  ``d`` (eq. (14): ``|sigma T_s* - (sigma - 1) d| <= x0_hat``), shrunk by ``margin``;
* **anti-windup** by conditional integration: the integrator stops when the output is
  saturated and the error would push it further out, and it is itself kept inside the
  output range;
* optional **load feed-forward** ``T_s* += d`` (off by default: the paper's plain PI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca

from tscontrol.errors import InputError
from tscontrol.models.abstract import reachable_limits as abstract_reachable_limits
from tscontrol.params import DrivePars


@dataclass(frozen=True)
class SpeedPIConfig:
    """Tuning of the speed PI (see the module docstring).

    Parameters
    ----------
    f_n : float
        Natural frequency of the pole placement [Hz], finite and > 0 (8.67: Table 1's,
        section 5; other drives: :func:`tscontrol.control.tuning.derive_speed_pi`).
    zeta : float
        Damping, finite and > 0.
    margin : float
        The output is limited to ``margin`` of the holdable references, in (0, 1].
    load_feedforward : bool
        Add the load estimate to the output.

    Raises
    ------
    InputError
        A value out of its range.
    """

    f_n: float = 8.67
    zeta: float = 1.0
    margin: float = 0.98
    load_feedforward: bool = False

    def __post_init__(self):
        for name, ok, what in (("f_n", _positive(self.f_n), "finite and > 0 [Hz]"),
                               ("zeta", _positive(self.zeta), "finite and > 0"),
                               ("margin", _positive(self.margin) and self.margin <= 1.0, "in (0, 1]")):
            if not ok:
                raise InputError(f"SpeedPIConfig.{name} must be {what}, got {getattr(self, name)!r}")


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and v > 0


def pi_gains(pars: DrivePars, cfg: SpeedPIConfig) -> tuple[float, float]:
    """``(K_p, K_i)`` by pole placement on ``1/(J_l s)``."""
    w = 2 * math.pi * cfg.f_n
    return 2 * cfg.zeta * w * pars.J_l / pars.p, w**2 * pars.J_l / pars.p


def reachable_limits(pars: DrivePars, d, margin: float = 1.0):
    """SX/float bounds ``(lo, hi)`` of the holdable T_s references with load ``d``, eq. (14)
    (:func:`tscontrol.models.abstract.reachable_limits` on ``pars.abstract``)."""
    return abstract_reachable_limits(pars.abstract, d, margin)


def speed_pi_expressions(pars: DrivePars, cfg: SpeedPIConfig, omega_ref, omega_l, integ, d):
    K_p, K_i = pi_gains(pars, cfg)
    a = pars.abstract
    d = ca.fmin(ca.fmax(d, -10 * a.x0_hat), 10 * a.x0_hat)
    lo, hi = reachable_limits(pars, d, cfg.margin)
    lo = ca.fmin(lo, hi)
    e = ca.fmin(ca.fmax(omega_ref - omega_l, -1e6), 1e6)
    integ = ca.fmin(ca.fmax(integ, lo), hi)
    ff = d if cfg.load_feedforward else 0.0
    u_raw = K_p * e + integ + ff
    T_s_ref = ca.fmin(ca.fmax(u_raw, lo), hi)
    push_out = ca.logic_or(ca.logic_and(u_raw > hi, e > 0), ca.logic_and(u_raw < lo, e < 0))
    integ_next = ca.if_else(push_out, integ, integ + K_i * pars.h * e)
    integ_next = ca.fmin(ca.fmax(integ_next, lo), hi)
    return T_s_ref, integ_next, ca.logic_or(u_raw > hi, u_raw < lo)


@lru_cache(maxsize=32)
def _speed_pi_function(pars: DrivePars, cfg: SpeedPIConfig) -> ca.Function:
    omega_ref, omega_l, integ, d = (ca.SX.sym(n) for n in ("omega_ref", "omega_l", "integ", "d"))
    T_s_ref, integ_next, sat = speed_pi_expressions(pars, cfg, omega_ref, omega_l, integ, d)
    return ca.Function(
        "speed_pi",
        [omega_ref, omega_l, integ, d],
        [T_s_ref, integ_next, sat],
        ["omega_ref", "omega_l", "integ", "d"],
        ["T_s_ref", "integ_next", "saturated"],
    )


def speed_pi_function(pars: DrivePars, config: SpeedPIConfig | None = None) -> ca.Function:
    """The speed PI as a CasADi SX Function ``"speed_pi"``.

    Inputs: ``omega_ref`` and ``omega_l`` [rad/s el.], integrator state ``integ`` [Nm],
    estimated load torque ``d`` [Nm].  Outputs: ``T_s_ref`` [Nm] (inside the reachable
    range), ``integ_next``, ``saturated`` (0/1).
    """
    return _speed_pi_function(pars, config or SpeedPIConfig())
