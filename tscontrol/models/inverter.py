"""Two-level voltage source inverter, eq. (5).

Duty cycles ``d_a, d_b, d_c`` in [0, 1] give the period-mean stator voltage in the
alpha-beta frame; the reachable set is the hexagon with vertices ``2/3 v_dc`` at
multiples of 60 degrees and inner radius ``v_dc/sqrt(3)``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

#: Clarke matrix of eq. (5) without the 2/3 v_dc factor.
CLARKE = np.array([[1.0, -0.5, -0.5], [0.0, np.sqrt(3) / 2, -np.sqrt(3) / 2]])
#: Outward unit normals (6, 2) of the hexagon's edges, at 30 + k 60 degrees; the edges lie at
#: the distance ``v_dc/sqrt(3)`` from the origin.
HEXAGON_NORMALS = np.array([[np.cos(np.pi / 6 + k * np.pi / 3), np.sin(np.pi / 6 + k * np.pi / 3)] for k in range(6)])
#: The eight switching states (a, b, c); 000 and 111 both give the zero vector.
SWITCH_STATES = np.array(list(itertools.product((0, 1), repeat=3)), dtype=float)


def basic_vectors(v_dc: float) -> np.ndarray:
    """The seven distinct basic vectors (zero first, then the six active ones by angle), (7, 2) [V]."""
    active = [2.0 / 3.0 * v_dc * np.array([np.cos(k * np.pi / 3), np.sin(k * np.pi / 3)]) for k in range(6)]
    return np.vstack([np.zeros(2)] + active)


def active_states() -> np.ndarray:
    """Switching states (6, 3) of the six active vectors, ordered by angle 0, 60, ..., 300 deg."""
    return np.array(
        [[1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1], [1, 0, 1]], dtype=float
    )


def clarke(x_abc):
    """Amplitude-invariant Clarke transform ``(x_alpha, x_beta)`` of three phase values
    (``2/3 CLARKE x_abc``, eq. (5)); SX or floats."""
    return (2.0 * x_abc[0] - x_abc[1] - x_abc[2]) / 3.0, (x_abc[1] - x_abc[2]) / math.sqrt(3.0)


def inverter_voltage(duty, v_dc):
    """The period-mean stator voltage ``v_ab`` (2,) [V] of the duty cycles (3,), eq. (5) (SX)."""
    return 2.0 / 3.0 * v_dc * ca.DM(CLARKE) @ duty


def hexagon_projection(v_ab, floor=None):
    """The largest projection ``max_k n_k . v_ab`` [V] on the six edge normals
    :data:`HEXAGON_NORMALS` (SX); with ``floor``, at least ``floor``.  ``v_ab`` is inside
    the hexagon of inner radius ``r`` when this is at most ``r``.

    Opposite normals project to opposite values, so this is the largest of ``|n_k . v_ab|``
    over three of them, at 30, 90 and 150 degrees: ``|(sqrt(3)/2) v_alpha +- v_beta/2|`` and
    ``|v_beta|`` (three products instead of twelve).
    """
    a = (math.sqrt(3.0) / 2.0) * v_ab[0]
    b = 0.5 * v_ab[1]
    proj = ca.fmax(ca.fmax(ca.fabs(a + b), ca.fabs(b - a)), ca.fabs(v_ab[1]))
    return proj if floor is None else ca.fmax(proj, floor)


def svm_duty(v_ab, v_dc):
    """Centred space-vector modulation (min-max zero-sequence injection) of ``v_ab`` [V],
    duty cycles (3,) clipped to [0, 1] (SX): the exact inverse of eq. (5) inside the hexagon."""
    # the phase voltages v_a = v_alpha, v_b,c = h +- t (h = -v_alpha/2, t = sqrt(3)/2 v_beta):
    # the larger of v_b, v_c is h + |t| and the smaller h - |t|, so the extremes of the three
    # take one fmax and one fmin (the same values as over all three)
    h = -0.5 * v_ab[0]
    t = (math.sqrt(3.0) / 2.0) * v_ab[1]
    at = ca.fabs(t)
    v_abc = ca.vertcat(v_ab[0], h + t, h - t)
    v0 = 0.5 * (ca.fmax(v_ab[0], h + at) + ca.fmin(v_ab[0], h - at))
    dd = 0.5 + (v_abc - v0) / v_dc
    return ca.fmin(ca.fmax(dd, 0.0), 1.0)


@dataclass(frozen=True, eq=False)
class InverterModel:
    """Named CasADi Functions of the VSI (build with :func:`inverter_model`).

    Attributes
    ----------
    voltage : casadi.Function
        ``voltage(duty, v_dc) -> v_ab``, eq. (5).
    hexagon_margin : casadi.Function
        ``hexagon_margin(v_ab, v_dc) -> margin`` [V]: distance from the hexagon's
        boundary, positive inside (``v_dc/sqrt(3)`` minus the largest projection on
        the six edge normals).
    duty : casadi.Function
        ``duty(v_ab, v_dc) -> duty``: centred space-vector modulation (min-max
        zero-sequence injection); exact inverse of ``voltage`` inside the hexagon,
        duty cycles clipped to [0, 1] outside.
    """

    voltage: ca.Function
    hexagon_margin: ca.Function
    duty: ca.Function


@lru_cache(maxsize=1)
def inverter_model() -> InverterModel:
    """Build the VSI Functions (parameter-free: ``v_dc`` is an input)."""
    duty = ca.SX.sym("duty", 3)
    v_dc = ca.SX.sym("v_dc")
    v = ca.SX.sym("v_ab", 2)
    voltage = ca.Function("vsi_voltage", [duty, v_dc], [inverter_voltage(duty, v_dc)], ["duty", "v_dc"], ["v_ab"])
    margin = v_dc / np.sqrt(3.0) - hexagon_projection(v)
    hexagon_margin = ca.Function("hexagon_margin", [v, v_dc], [margin], ["v_ab", "v_dc"], ["margin"])
    duty_f = ca.Function("svm_duty", [v, v_dc], [svm_duty(v, v_dc)], ["v_ab", "v_dc"], ["duty"])
    return InverterModel(voltage=voltage, hexagon_margin=hexagon_margin, duty=duty_f)
