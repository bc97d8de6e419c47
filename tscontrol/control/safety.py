"""Protection layer of the controller: over-current and dc-link trips with a latched fault.

A rig's controller must not keep modulating when a measurement says the hardware is in
trouble.  :func:`safety_expressions` (SX, part of ``controller_step``) checks, every period:

* **over-current**: any measured phase current, or the measured ``|i_s|``, above
  ``trip_current * I_max`` (default 1.3: beyond the controller's own limit with margin for
  noise, below a typical power stage's hardware trip);
* **dc link** outside ``[v_dc_min, v_dc_max]`` (default 0.5 and 1.3 of the nominal ``v_dc``:
  under-voltage, or a brake chopper that failed);

and latches a fault.  While the fault is latched the duty cycles are ``0.5, 0.5, 0.5``: the
zero vector for the whole period, i.e. the active short circuit of the windings, the safe
state of a PMSM at any speed (no uncontrolled regeneration into the dc link).  Only
``Controller.reset()`` (a new memory vector) clears it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from tscontrol.params import DrivePars


@dataclass(frozen=True)
class SafetyConfig:
    """Trip levels (``enabled=False`` removes the layer)."""

    enabled: bool = True
    trip_current: float = 1.3
    v_dc_min: float = 0.5
    v_dc_max: float = 1.3


def safety_expressions(pars: DrivePars, cfg: SafetyConfig, i_abc, i_s, v_dc, fault_prev, duty):
    """``(duty_out, fault)``: the duty cycles after the protection and the latched fault flag."""
    if not cfg.enabled:
        return duty, ca.DM(0.0)
    I_trip = cfg.trip_current * pars.I_max
    over = ca.logic_or(ca.mmax(ca.fabs(i_abc)) > I_trip, i_s > I_trip)
    dc_bad = ca.logic_or(v_dc < cfg.v_dc_min * pars.v_dc, v_dc > cfg.v_dc_max * pars.v_dc)
    fault = ca.logic_or(fault_prev > 0.5, ca.logic_or(over, dc_bad))
    duty_out = ca.if_else(fault, ca.DM([0.5, 0.5, 0.5]), duty)
    return duty_out, ca.if_else(fault, 1.0, 0.0)
