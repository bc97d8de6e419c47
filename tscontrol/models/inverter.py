"""Two-level voltage source inverter, eq. (5).

Duty cycles ``d_a, d_b, d_c`` in [0, 1] give the period-mean stator voltage in the
alpha-beta frame; the reachable set is the hexagon with vertices ``2/3 v_dc`` at
multiples of 60 degrees and inner radius ``v_dc/sqrt(3)``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

#: Clarke matrix of eq. (5) without the 2/3 v_dc factor.
CLARKE = np.array([[1.0, -0.5, -0.5], [0.0, np.sqrt(3) / 2, -np.sqrt(3) / 2]])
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
    voltage = ca.Function(
        "vsi_voltage", [duty, v_dc], [2.0 / 3.0 * v_dc * ca.DM(CLARKE) @ duty], ["duty", "v_dc"], ["v_ab"]
    )
    normals = ca.DM([[np.cos(np.pi / 6 + k * np.pi / 3), np.sin(np.pi / 6 + k * np.pi / 3)] for k in range(6)])
    proj = normals @ v
    margin = v_dc / np.sqrt(3.0) - ca.mmax(proj)
    hexagon_margin = ca.Function("hexagon_margin", [v, v_dc], [margin], ["v_ab", "v_dc"], ["margin"])
    # inverse Clarke (phase voltages), then centre them in the carrier range
    v_abc = ca.DM(CLARKE.T) @ v
    v0 = 0.5 * (ca.mmax(v_abc) + ca.mmin(v_abc))
    dd = 0.5 + (v_abc - v0) / v_dc
    dd = ca.fmin(ca.fmax(dd, 0.0), 1.0)
    duty_f = ca.Function("svm_duty", [v, v_dc], [dd], ["v_ab", "v_dc"], ["duty"])
    return InverterModel(voltage=voltage, hexagon_margin=hexagon_margin, duty=duty_f)
