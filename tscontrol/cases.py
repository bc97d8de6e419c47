"""The shared, seeded case generator (STPM benchmark, SQTOC gap, comparison harness).

A case is one torsional-torque step of the abstract two-mass system: an initial
operating point, a reference ``x3_ref`` and a constant load ``d``.  Case ``i`` of seed
``s`` is drawn from ``numpy.random.default_rng([s, i])`` alone, so any case can be
re-run by itself (``tscontrol compare --seed s --only i``) and adding cases never
changes the earlier ones.

Distribution (documented in the README, pinned in ``tests/test_cases.py``):

* load ``d`` uniform in ``[-3, 3]`` Nm;
* initial steady state at a torsional torque ``x3_from`` uniform over the references
  reachable with that load (shrunk by 5 % so the torque limit is never the steady state);
* with probability 1/2 the shaft oscillates: ``(x1, x2)`` displaced from the steady point
  by an amplitude uniform in ``[0, 15]`` rad/s at a uniform phase (``x3`` follows from
  the invariant ``x1 = k1 (x0 - sigma x3)``), a torsional-torque swing of up to about 4 Nm;
* with probability 1/2 the drive is turning: load speed uniform in ``+-2 pi 50`` rad/s
  (electrical), otherwise at rest (used only by the drive plants);
* reference ``x3_ref`` uniform over the same reachable range, redrawn until the step
  ``|x3_ref - x3(0)|`` is at least 0.5 Nm;
* with ``mismatch = f > 0``, plant-parameter factors uniform in ``[1-f, 1+f]`` for
  ``J_m, J_l, c, L_q, psi_m`` (the controller keeps the nominal parameters).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from tscontrol.models.abstract import abstract_state, steady_state
from tscontrol.params import DrivePars

MISMATCH_KEYS = ("J_m", "J_l", "c", "L_q", "psi_m")
D_MAX = 3.0
OSC_AMPLITUDE_MAX = 15.0
RANGE_SHRINK = 0.95
MIN_STEP = 0.5


@dataclass(frozen=True)
class Case:
    """One step case (plain data; JSON-serialisable via :meth:`to_dict`).

    Attributes
    ----------
    seed, index : int
        Identify the case: it is drawn from ``default_rng([seed, index])``.
    x_init : tuple of 4 float
        Initial abstract state (eq. (9)).
    x3_ref : float
        Torsional-torque reference [Nm].
    d : float
        Load torque [Nm].
    omega_l0 : float
        Initial load speed [rad/s, electrical] (drive plants only).
    oscillating : bool
        Whether the shaft oscillates initially.
    plant_factors : dict
        Multiplicative plant-parameter mismatch, e.g. ``{"J_m": 1.07}``.
    """

    seed: int
    index: int
    x_init: tuple
    x3_ref: float
    d: float
    omega_l0: float = 0.0
    oscillating: bool = False
    plant_factors: dict = field(default_factory=dict)

    @property
    def step(self) -> float:
        """Size of the torsional-torque step ``x3_ref - x3(0)`` [Nm]."""
        return self.x3_ref - self.x_init[3]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["x_init"] = list(self.x_init)
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "Case":
        data = dict(data)
        data["x_init"] = tuple(float(v) for v in data["x_init"])
        data["plant_factors"] = dict(data.get("plant_factors") or {})
        return cls(**data)

    def plant_pars(self, pars: DrivePars) -> DrivePars:
        """The plant's parameters: ``pars`` with this case's mismatch applied."""
        return pars.scaled(**self.plant_factors) if self.plant_factors else pars

    def x_init_for(self, pars: DrivePars, plant_pars: DrivePars) -> tuple:
        """The initial state in the abstract coordinates (eq. (9)) of ``plant_pars``.

        ``x_init`` is in the coordinates of ``pars``; the physical state (``T_e = x0``,
        ``omega_m - omega_l = x2``, ``T_s = x3``) is the same for any plant, and
        ``x1 = k1 (x0 - sigma x3)`` takes the plant's ``k1`` and ``sigma``.  (An optimum of
        the plant computed from the nominal ``x1`` would start off its own invariant.)
        """
        if plant_pars == pars:
            return self.x_init
        x0, _, x2, x3 = self.x_init
        T_e, x1, _, T_s = abstract_state(plant_pars.abstract, x0, x2, x3, 0.0)
        return (T_e, x1, x2, T_s)


def make_case(pars: DrivePars, seed: int, index: int, mismatch: float = 0.0) -> Case:
    """Draw case ``index`` of ``seed`` (see the module docstring for the distribution)."""
    a = pars.abstract
    rng = np.random.default_rng([int(seed), int(index)])
    d = rng.uniform(-D_MAX, D_MAX)
    lo, hi = a.reachable_range(d)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * RANGE_SHRINK
    x3_from = rng.uniform(mid - half, mid + half)
    x0, x1, x2, _ = steady_state(a, x3_from, d)
    oscillating = bool(rng.uniform() < 0.5)
    if oscillating:
        amp = rng.uniform(0.0, OSC_AMPLITUDE_MAX)
        phase = rng.uniform(0.0, 2 * np.pi)
        x1 += amp * np.cos(phase)
        x2 = amp * np.sin(phase)
    x3 = (x0 - x1 / a.k1) / a.sigma
    turning = bool(rng.uniform() < 0.5)
    omega_l0 = rng.uniform(-2 * np.pi * 50, 2 * np.pi * 50) if turning else 0.0
    while True:
        x3_ref = rng.uniform(mid - half, mid + half)
        if abs(x3_ref - x3) >= MIN_STEP:
            break
    factors = {}
    if mismatch > 0:
        factors = {k: float(rng.uniform(1 - mismatch, 1 + mismatch)) for k in MISMATCH_KEYS}
    return Case(
        seed=int(seed),
        index=int(index),
        x_init=(float(x0), float(x1), float(x2), float(x3)),
        x3_ref=float(x3_ref),
        d=float(d),
        omega_l0=float(omega_l0),
        oscillating=oscillating,
        plant_factors=factors,
    )


def generate_cases(pars: DrivePars, n: int, seed: int = 0, mismatch: float = 0.0) -> list[Case]:
    """The first ``n`` cases of ``seed``."""
    return [make_case(pars, seed, i, mismatch) for i in range(n)]


def step_case(pars: DrivePars, x3_ref: float, x3_from: float = 0.0, d: float = 0.0, omega_l0: float = 0.0) -> Case:
    """A step from rest at ``x3_from`` to ``x3_ref`` (e.g. Fig. 4: 0 -> -7.3 Nm)."""
    a = pars.abstract
    a.check_reachable(x3_from, d, name="x3_from")
    a.check_reachable(x3_ref, d)
    x0, x1, x2, _ = steady_state(a, x3_from, d)
    return Case(seed=-1, index=-1, x_init=(x0, x1, x2, float(x3_from)), x3_ref=float(x3_ref), d=float(d), omega_l0=float(omega_l0))


def small_step_cases(pars: DrivePars, n: int, seed: int = 1) -> list[Case]:
    """``n`` seeded steps of 0.2-2 Nm from rest, loads within +-3 Nm, both ends inside the
    reachable range (the start within 85 %, the reference within 95 % of it): the small-step set
    of issue 12's goals (``benchmarks/bench_sqtoc_gap.py``; seed 1 there)."""
    rng = np.random.default_rng(seed)
    a = pars.abstract
    out = []
    while len(out) < n:
        d = rng.uniform(-3, 3)
        lo, hi = a.reachable_range(d)
        x3_from = rng.uniform(0.85 * lo, 0.85 * hi)
        step = rng.uniform(0.2, 2.0) * rng.choice([-1, 1])
        if 0.95 * lo < x3_from + step < 0.95 * hi:
            out.append(step_case(pars, x3_from + step, x3_from, d))
    return out
