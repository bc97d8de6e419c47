"""Drive parameters (Table 1 of the paper plus documented assumptions).

All physical parameters live in one frozen dataclass, :class:`DrivePars`; every
quantity derived from them for the abstract model (eqs. (4), (10), (12), (13),
(34)) is computed in exactly one place, :meth:`AbstractPars.from_drive`.

Units are SI; speeds and angles are *electrical* (rad/s, rad), as in eq. (1).

The paper leaves out several values; the choices below are documented in the
README ("Parameters the paper leaves out") and pinned by ``tests/test_params.py``:

* ``v_dc = 560 V``: a 400 V-class industrial inverter's rectified dc link.
* ``modulation_margin = 0.9``: section 5 sets the maximum actuation to 90 % of u_hat.
* ``I_max = 15 A`` (peak phase current).  The torque limit ``x0_hat`` is the MTPA
  torque at ``I_max`` (15.49 Nm for Table 1).
* ``b_s = 0``: shaft damping [Nm s/rad, mechanical], not in the paper's model.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from tscontrol.errors import InputError, ParameterError, UnreachableReferenceError


@dataclass(frozen=True)
class DrivePars:
    """Physical parameters of the inverter-fed PMSM two-mass drive.

    Parameters
    ----------
    p : int
        Pole-pair number [-].
    r_s : float
        Stator resistance [Ohm].
    psi_m : float
        Permanent-magnet flux linkage [Wb].
    L_d, L_q : float
        d- and q-axis inductances [H].
    J_m, J_l : float
        Motor and load inertia [kg m^2].
    c : float
        Shaft stiffness [Nm/rad] (mechanical radians).
    h : float
        Sampling (and PWM) period [s].
    v_dc : float
        Dc-link voltage [V] (not in the paper; 560 V assumed).
    modulation_margin : float
        Fraction of the linear-modulation limit ``v_dc/sqrt(3)`` the controller
        may use (section 5: 0.9).
    I_max : float
        Peak phase-current limit [A] (not in the paper; 15 A assumed).
    b_s : float
        Shaft damping [Nm s/rad] (mechanical); the paper's model has none.
    """

    p: int = 3
    r_s: float = 2.2
    psi_m: float = 0.226
    L_d: float = 8.4e-3
    L_q: float = 11.1e-3
    J_m: float = 3.265e-3
    J_l: float = 8.815e-3
    c: float = 260.657
    h: float = 46.088e-6
    v_dc: float = 560.0
    modulation_margin: float = 0.9
    I_max: float = 15.0
    b_s: float = 0.0

    def __post_init__(self):
        validate(self)

    # ------------------------------------------------------------------ derived
    @cached_property
    def abstract(self) -> "AbstractPars":
        """Derived quantities of the abstract model, see :class:`AbstractPars`."""
        return AbstractPars.from_drive(self)

    def replace(self, **changes) -> "DrivePars":
        """Return a copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    def scaled(self, **factors) -> "DrivePars":
        """Return a copy with fields multiplied by factors, e.g. ``scaled(J_m=1.2)``."""
        return self.replace(**{k: getattr(self, k) * v for k, v in factors.items()})

    # --------------------------------------------------------------------- I/O
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "DrivePars":
        """Build from a mapping; unknown keys and wrong types raise :class:`ParameterError`."""
        names = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in data.items():
            if key not in names:
                raise ParameterError(
                    f"unknown parameter {key!r} (known: {', '.join(names)})", key, value
                )
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(
                    f"parameter {key!r} must be a number, got {value!r}", key, value
                )
            if key == "p":
                if not math.isfinite(value) or float(value) != int(value):
                    raise ParameterError(
                        f"parameter 'p' must be a positive integer, got {value!r}", key, value
                    )
                value = int(value)
            else:
                value = float(value)
            kwargs[key] = value
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path) -> "DrivePars":
        """Load from a TOML file: top-level keys or a ``[drive]`` table."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ParameterError(f"cannot read parameter file {str(path)!r}: {exc.strerror}") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"parameter file {str(path)!r} is not valid TOML: {exc}") from None
        if "drive" in data and isinstance(data["drive"], dict):
            extra = [k for k in data if k != "drive"]
            if extra:
                raise ParameterError(
                    f"unknown parameter {extra[0]!r} beside the [drive] table", extra[0], data[extra[0]]
                )
            data = data["drive"]
        return cls.from_dict(data)

    def to_toml(self, path=None) -> str:
        """Serialise to TOML (``[drive]`` table); write to ``path`` if given."""
        lines = ["[drive]"]
        for key, value in self.to_dict().items():
            lines.append(f"{key} = {value!r}" if key == "p" else f"{key} = {float(value)!r}")
        text = "\n".join(lines) + "\n"
        if path is not None:
            Path(path).write_text(text)
        return text


_POSITIVE = ("p", "psi_m", "L_d", "L_q", "J_m", "J_l", "c", "h", "v_dc", "I_max")

#: Plausibility ranges ``(low, high, why)`` of the physical parameters (SI units), checked by
#: :func:`validate` after the sign checks.  They are wide (every industrial PMSM from a
#: 10 W servo to a MW machine fits) and exist to catch a wrong unit or a typo, e.g.
#: ``J_m = 1e300`` or an inductance in mH entered as H.
PLAUSIBLE = {
    "p": (1, 50, "pole-pair numbers of PMSMs are 1 to about 50 (large direct drives)"),
    "r_s": (0.0, 100.0, "a stator resistance above 100 Ohm is no motor winding"),
    "psi_m": (1e-3, 10.0, "magnet flux linkages of PMSMs are 1 mWb to a few Wb"),
    "L_d": (1e-6, 1.0, "stator inductances of PMSMs are 1 uH to about 1 H"),
    "L_q": (1e-6, 1.0, "stator inductances of PMSMs are 1 uH to about 1 H"),
    "J_m": (1e-7, 1e3, "rotor inertias are 0.1 g cm^2 (micro servo) to about 1000 kg m^2"),
    "J_l": (1e-7, 1e3, "load inertias are 0.1 g cm^2 to about 1000 kg m^2"),
    "c": (1e-1, 1e8, "shaft stiffnesses are 0.1 Nm/rad (a soft coupling) to 1e8 Nm/rad"),
    "h": (1e-6, 1e-3, "PWM periods of inverters are 1 us to 1 ms"),
    "v_dc": (1.0, 1e4, "dc links are 1 V to 10 kV"),
    "I_max": (1e-3, 1e5, "current limits are 1 mA to 100 kA"),
}
#: Ratio ranges ``(low, high, why)`` of parameter pairs.
PLAUSIBLE_RATIOS = {
    ("J_l", "J_m"): (0.01, 100.0, "outside it the drive is one rigid mass to the motor "
                     "(sigma = 1 + J_m/J_l leaves [1.01, 101]) and the shaft cannot be controlled from it"),
    ("L_q", "L_d"): (0.1, 10.0, "saliency ratios of PM machines (PM-assisted reluctance ones included) are within 0.1 to 10"),
}
#: The shaft's resonance period must span at least this many sampling periods.
MIN_RESONANCE_SAMPLES = 8.0
#: The torque limit must be at least this many periods of full-actuation torque slew.
MIN_TORQUE_SLEW_PERIODS = 2.0


def _fmt(v) -> str:
    return f"{v:g}"


def validate(pars: DrivePars) -> None:
    """Reject parameters without physical sense; the error names key, value and reason.

    Checks, in this order: every field a finite number; the positive ones ``> 0``
    (``r_s, b_s >= 0``, ``0 < modulation_margin <= 1``); the plausibility ranges
    :data:`PLAUSIBLE` and :data:`PLAUSIBLE_RATIOS`; a usable torque limit; then what the
    method needs of the drive:

    * the resonance period ``2 pi/omega_c`` (eq. (4)) spans at least
      :data:`MIN_RESONANCE_SAMPLES` = 8 periods ``h``: the time-optimal law switches only at
      sampling instants and the inner torque loop needs one period to act (the cascade's
      delay is two), so with fewer samples per period the shaft turns more than 45 degrees
      between decisions;
    * the torque limit ``x0_hat`` is at least :data:`MIN_TORQUE_SLEW_PERIODS` = 2 periods of
      the full-actuation slew ``u_hat h/tau0`` (eqs. (7), (12)): else a single PWM period at
      full voltage moves the torque across more than half its range, and the torque the
      drive can make is negligible against what one period of the inner loop does (e.g.
      ``I_max = 0.5`` A on Table 1: 0.51 Nm against 1.23 Nm per period).
    """
    for f in dataclasses.fields(pars):
        value = getattr(pars, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"parameter {f.name!r} must be a number, got {value!r}", f.name, value)
        if not math.isfinite(value):
            raise ParameterError(f"parameter {f.name!r} must be finite, got {value!r}", f.name, value)
    for key in _POSITIVE:
        value = getattr(pars, key)
        if value <= 0:
            raise ParameterError(f"parameter {key!r} must be > 0, got {value!r}", key, value)
    if not 0 < pars.modulation_margin <= 1:
        raise ParameterError(
            f"parameter 'modulation_margin' must be in (0, 1], got {pars.modulation_margin!r}",
            "modulation_margin",
            pars.modulation_margin,
        )
    if pars.r_s < 0:
        raise ParameterError(f"parameter 'r_s' must be >= 0, got {pars.r_s!r}", "r_s", pars.r_s)
    if pars.b_s < 0:
        raise ParameterError(f"parameter 'b_s' must be >= 0, got {pars.b_s!r}", "b_s", pars.b_s)
    # The torque limit must be usable (checked before the ranges: it is the clearer message).
    T_max = mtpa_torque(pars, pars.I_max)
    if not T_max > 1e-6:
        raise ParameterError(
            f"parameter 'I_max' = {pars.I_max!r} A gives no usable torque ({T_max:.3g} Nm)",
            "I_max",
            pars.I_max,
        )
    for key, (lo, hi, why) in PLAUSIBLE.items():
        value = getattr(pars, key)
        if not lo <= value <= hi:
            raise ParameterError(
                f"parameter {key!r} = {value!r} is outside the plausible range "
                f"[{_fmt(lo)}, {_fmt(hi)}] ({why})",
                key,
                value,
            )
    for (num, den), (lo, hi, why) in PLAUSIBLE_RATIOS.items():
        ratio = getattr(pars, num) / getattr(pars, den)
        if not lo <= ratio <= hi:
            raise ParameterError(
                f"parameter {num!r} = {getattr(pars, num)!r}: the ratio {num}/{den} = {ratio:.4g} is "
                f"outside [{_fmt(lo)}, {_fmt(hi)}] ({why})",
                num,
                getattr(pars, num),
            )
    if pars.h * resonance_frequency(pars) >= math.pi:
        raise ParameterError(
            f"parameter 'h' = {pars.h!r} s is at least half the shaft resonance period "
            "(sampling cannot control the resonance)",
            "h",
            pars.h,
        )
    samples = 2.0 * math.pi / (pars.h * resonance_frequency(pars))
    if samples < MIN_RESONANCE_SAMPLES:
        raise ParameterError(
            f"parameter 'h' = {pars.h!r} s: the shaft resonance period "
            f"({2e3 * math.pi / resonance_frequency(pars):.4g} ms) spans only {samples:.3g} sampling periods, "
            f"the method needs >= {MIN_RESONANCE_SAMPLES:g} (the time-optimal law switches at samples and "
            "the inner torque loop needs a period to act)",
            "h",
            pars.h,
        )
    u_hat = voltage_limit(pars)
    slew = u_hat * pars.h * 3.0 * pars.p * pars.psi_m / (2.0 * pars.L_q)  # u_hat h / tau0, eqs. (7), (12)
    if T_max < MIN_TORQUE_SLEW_PERIODS * slew:
        raise ParameterError(
            f"parameter 'I_max' = {pars.I_max!r} A: the torque limit {T_max:.4g} Nm is negligible, less than "
            f"{MIN_TORQUE_SLEW_PERIODS:g} periods of the full-voltage torque slew ({slew:.4g} Nm per period "
            "= u_hat h/tau0): one PWM period would cross more than half the torque range (raise I_max or shorten h)",
            "I_max",
            pars.I_max,
        )


def resonance_frequency(pars: DrivePars) -> float:
    """Resonant angular frequency ``omega_c`` of the shaft, eq. (4) [rad/s]."""
    return math.sqrt(pars.c * (pars.J_m + pars.J_l) / (pars.J_m * pars.J_l))


def electromagnetic_torque(pars: DrivePars, i_d, i_q):
    """Electromagnetic torque eq. (2) [Nm]; plain arithmetic, so floats, numpy arrays and
    CasADi SX all work (``pars`` may be any object with ``p, psi_m, L_d, L_q``)."""
    return 1.5 * pars.p * (pars.psi_m * i_q + (pars.L_d - pars.L_q) * i_d * i_q)


def mtpa_currents(pars: DrivePars, I_s: float) -> tuple[float, float]:
    """MTPA dq currents for a current amplitude ``I_s`` [A] (positive torque).

    The maximum-torque-per-ampere point solves eq. (48) = 0 on the circle
    ``i_d^2 + i_q^2 = I_s^2``; written in a form that stays exact for ``L_d = L_q``.  ``I_s``
    may be an array (numpy).
    """
    dL = pars.L_q - pars.L_d
    i_d = -2.0 * dL * I_s**2 / (pars.psi_m + np.sqrt(pars.psi_m**2 + 8.0 * dL**2 * I_s**2))
    i_q = np.sqrt(np.maximum(I_s**2 - i_d**2, 0.0))
    return (float(i_d), float(i_q)) if np.ndim(I_s) == 0 else (i_d, i_q)


def mtpa_torque(pars: DrivePars, I_s: float) -> float:
    """Electromagnetic torque eq. (2) at the MTPA point of amplitude ``I_s`` [Nm]."""
    i_d, i_q = mtpa_currents(pars, I_s)
    return electromagnetic_torque(pars, i_d, i_q)


def voltage_limit(pars: DrivePars) -> float:
    """``u_hat = modulation_margin v_dc/sqrt(3)`` [V]: the phase voltage the cascade uses (eq. (8),
    section 5's 90 % of the hexagon's inscribed circle)."""
    return pars.modulation_margin * pars.v_dc / math.sqrt(3.0)


def check_current_holdable(pars: DrivePars) -> None:
    """Refuse a drive whose inverter cannot hold its current limit at standstill: the resistive
    drop ``r_s I_max`` at least ``u_hat = modulation_margin v_dc/sqrt(3)`` (the deployed
    loop's check, :func:`tscontrol.sim.scenarios.check_deployable`; the abstract model of
    eq. (7) has no resistance).  Raises :class:`~tscontrol.errors.ParameterError` naming
    ``r_s``; Table 1: 33 V against 291 V."""
    u_hat = voltage_limit(pars)
    if pars.r_s * pars.I_max >= u_hat:
        raise ParameterError(
            f"parameter 'r_s' = {pars.r_s!r} Ohm: the resistive drop at the current limit, r_s I_max = "
            f"{pars.r_s * pars.I_max:.4g} V, is at least the voltage the inverter gives, u_hat = {u_hat:.4g} V "
            "(modulation_margin v_dc/sqrt(3)): the current limit cannot even be held at standstill "
            "(lower I_max or raise v_dc)",
            "r_s",
            pars.r_s,
        )


def mtpa_slew_factor(pars: DrivePars, n: int = 256) -> float:
    """Least torque slew of the inner loop along MTPA, over the slew eq. (7) assumes [-].

    The abstract model (eqs. (7), (12)) slews the torque at ``u_hat/tau0 = u_hat 3 p psi_m /
    (2 L_q)``: the whole voltage on the q axis, ``i_d = 0``.  An inner loop that follows
    MTPA (eq. (48), the PTC) moves ``i_d`` with ``i_q``; at standstill the voltage
    ``(L_d i_d', L_q i_q')`` with ``(i_d', i_q')`` along the MTPA curve, ``|v| <= u_hat``,
    gives the torque rate ``dT/dI I'``.  The result is the least ratio of that rate to
    ``u_hat/tau0`` over ``n`` amplitudes in ``(0, I_max]``.

    The resistive drop is left out, as in eq. (7): it takes its share of the voltage only at
    large currents (Table 1: 33 V of 291 V at ``I_max``), and counted in this least value it
    would slow every plan for what happens near the limit; a drop that takes the whole voltage
    is refused (:func:`check_current_holdable`).  1 where ``L_d = L_q``; where ``L_d < L_q``
    (Table 1) the torque rises faster than eq. (7) at large currents but not near zero, so
    also 1; where ``L_d > L_q`` MTPA needs ``i_d > 0`` and a share of the voltage goes to the
    slow d axis: down to 0.3 on such drives of ``benchmarks/bench_drives.py``.
    """
    return mtpa_slew_range(pars, n)[0]


def mtpa_slew_range(pars: DrivePars, n: int = 256) -> tuple[float, float]:
    """``(least, most)`` torque slew along MTPA over eq. (7)'s (:func:`mtpa_slew_factor`, the same
    ``n`` amplitudes).  Table 1: (1.000, 1.056); where ``L_d < L_q`` strongly the torque rises up
    to several times faster than eq. (7) at large currents."""
    a = pars.abstract
    u_hat, model = a.u_hat, a.u_hat / a.tau0
    dL = pars.L_q - pars.L_d
    I = np.linspace(pars.I_max / n, pars.I_max, n)
    s = np.sqrt(pars.psi_m**2 + 8.0 * dL**2 * I**2)
    i_d, i_q = mtpa_currents(pars, I)
    did = -2.0 * dL * (2.0 * I * (pars.psi_m + s) - I**2 * 8.0 * dL**2 * I / s) / (pars.psi_m + s) ** 2
    diq = (I - i_d * did) / np.maximum(i_q, 1e-300)
    dT = 1.5 * pars.p * ((pars.psi_m - dL * i_d) * diq - dL * i_q * did)
    rate = dT * u_hat / np.hypot(pars.L_d * did, pars.L_q * diq) / model  # |v| = u_hat along the curve
    return float(np.min(rate)), float(np.max(rate))


def mtpa_currents_for_torque(pars: DrivePars, T_e: float) -> tuple[float, float]:
    """MTPA currents ``(i_d, i_q)`` producing torque ``T_e`` [Nm] (bisection on the amplitude)."""
    target = abs(float(T_e))
    if target == 0.0:
        return 0.0, 0.0
    lo, hi = 0.0, 1.0
    while mtpa_torque(pars, hi) < target:
        hi *= 2.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mtpa_torque(pars, mid) < target:
            lo = mid
        else:
            hi = mid
    i_d, i_q = mtpa_currents(pars, 0.5 * (lo + hi))
    return i_d, math.copysign(i_q, T_e)


@dataclass(frozen=True)
class AbstractPars:
    """Derived quantities of the abstract two-mass model eq. (11).

    Attributes
    ----------
    omega_c : float
        Resonant angular frequency eq. (4) [rad/s].
    f_c : float
        Resonant frequency [Hz].
    sigma : float
        ``1 + J_m/J_l`` eq. (10) [-].
    k1 : float
        ``p/(J_m omega_c)`` eq. (10) [rad/(s N m) ... scaling of x1].
    tau0 : float
        ``2 L_q/(3 p psi_m)`` eq. (12) [V s/Nm]: ``dx0/dt = u/tau0``.
    k_u : float
        ``3 p^2 psi_m/(2 L_q J_m omega_c)`` eq. (12).
    tau3 : float
        ``p/c`` eq. (13).
    k_d : float
        ``p/J_l`` eq. (13).
    u_hat : float
        Maximum actuation ``modulation_margin * v_dc/sqrt(3)`` [V] (eq. (8), section 5).
    x0_hat : float
        Torque limit: MTPA torque at ``I_max`` [Nm].
    r : float
        Radius ``k_u u_hat/omega_c`` eq. (34) of the maximum-actuation circles.
    h : float
        Sampling period [s].
    i_d_max, i_q_max : float
        MTPA currents at ``I_max`` [A].
    """

    omega_c: float
    f_c: float
    sigma: float
    k1: float
    tau0: float
    k_u: float
    tau3: float
    k_d: float
    u_hat: float
    x0_hat: float
    r: float
    h: float
    i_d_max: float
    i_q_max: float

    @classmethod
    def from_drive(cls, pars: DrivePars) -> "AbstractPars":
        """The single place where the abstract model's quantities are computed."""
        omega_c = resonance_frequency(pars)  # (4)
        sigma = 1.0 + pars.J_m / pars.J_l  # (10)
        k1 = pars.p / (pars.J_m * omega_c)  # (10)
        tau0 = 2.0 * pars.L_q / (3.0 * pars.p * pars.psi_m)  # (12)
        k_u = 3.0 * pars.p**2 * pars.psi_m / (2.0 * pars.L_q * pars.J_m * omega_c)  # (12)
        tau3 = pars.p / pars.c  # (13)
        k_d = pars.p / pars.J_l  # (13)
        u_hat = voltage_limit(pars)  # (8), section 5
        i_d, i_q = mtpa_currents(pars, pars.I_max)
        x0_hat = mtpa_torque(pars, pars.I_max)
        r = k_u * u_hat / omega_c  # (34)
        return cls(
            omega_c=omega_c,
            f_c=omega_c / (2.0 * math.pi),
            sigma=sigma,
            k1=k1,
            tau0=tau0,
            k_u=k_u,
            tau3=tau3,
            k_d=k_d,
            u_hat=u_hat,
            x0_hat=x0_hat,
            r=r,
            h=pars.h,
            i_d_max=i_d,
            i_q_max=i_q,
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    # --------------------------------------------------------------- reachability
    def reachable_range(self, d: float = 0.0, margin: float = 1.0) -> tuple[float, float]:
        """Interval of torsional-torque references holdable with load ``d`` [Nm], eq. (14):
        ``|sigma x3 - (sigma - 1) d| <= margin x0_hat`` (floats or SX); the one home of this
        formula (:func:`tscontrol.models.abstract.reachable_limits` calls it)."""
        return (
            (-margin * self.x0_hat + (self.sigma - 1.0) * d) / self.sigma,
            (margin * self.x0_hat + (self.sigma - 1.0) * d) / self.sigma,
        )

    def check_reachable(self, x3_ref: float, d: float = 0.0, name: str = "x3_ref") -> None:
        """Raise :class:`UnreachableReferenceError` unless eq. (14) fits in ``|x0| <= x0_hat``.

        A reference ``x3_ref`` with load ``d`` is reachable only if
        ``|sigma x3_ref - (sigma-1) d| <= x0_hat``; non-finite input raises
        :class:`~tscontrol.errors.InputError`.  ``name`` labels the value in the message
        (e.g. ``"x3_from"`` for the torque a step starts from).
        """
        for label, v in ((name, x3_ref), ("d", d)):
            if not math.isfinite(v):
                raise InputError(f"{label} must be finite, got {v!r}")
        lo, hi = self.reachable_range(d)
        if not (lo - 1e-12 <= x3_ref <= hi + 1e-12):
            raise UnreachableReferenceError(x3_ref, d, lo, hi, name=name)
