"""Recorded-style test inputs of the SQTOC that reach every mode (tests and benchmarks/bench_codegen.py)."""

from __future__ import annotations

import numpy as np

from tscontrol.cases import make_case
from tscontrol.models import abstract_model, gamma_curve
from tscontrol.params import DrivePars


def sqtoc_samples(pars: DrivePars, n: int, rng) -> list[np.ndarray]:
    """``n`` random inputs ``[x (4, n), d, x3_ref, lqr_prev, omega_m, capture_prev (1, n)]`` of the SQTOC.

    A mixture meant to reach every mode: a quarter each of

    * states near the steady state of the reference (the LQR region and its edge), with
      the LQR latch on or off;
    * states on or near the Gamma curve of the reference (the switching surface);
    * the starts of the shared step cases (:mod:`tscontrol.cases`): steady states and
      oscillating shafts far from the reference;
    * a wide box (every state up to twice its natural range, also off the invariant).

    References are reachable for the load (eq. (14)), ``omega_m`` within +-2 pi 50 rad/s.
    """
    a = pars.abstract
    am = abstract_model(pars)
    gc = gamma_curve(pars)
    scale = np.array([a.x0_hat, a.r, a.r, a.x0_hat / a.sigma])
    d = rng.uniform(-3.0, 3.0, n)
    lo_hi = np.array([a.reachable_range(float(di)) for di in d])
    x3_ref = lo_hi[:, 0] + (0.02 + 0.96 * rng.uniform(0, 1, n)) * (lo_hi[:, 1] - lo_hi[:, 0])
    x_ss = np.asarray(am.steady_state.map(n)(x3_ref[None, :], d[None, :]))
    X = np.zeros((4, n))
    kind = np.arange(n) % 4
    # near the steady state: 0.1 % to 20 % of each range, log-uniform
    k0 = kind == 0
    mag = 10 ** rng.uniform(-3, np.log10(0.2), k0.sum())
    X[:, k0] = x_ss[:, k0] + scale[:, None] * mag * rng.normal(size=(4, k0.sum()))
    # on / near Gamma
    k1 = kind == 1
    x2 = rng.uniform(-1.5 * a.r, 1.5 * a.r, k1.sum())
    g, _ = gc.point.map(int(k1.sum()))(x2[None, :], x3_ref[None, k1], d[None, k1])
    g = np.asarray(g)
    X[:, k1] = g + scale[:, None] * 10 ** rng.uniform(-4, -1, k1.sum()) * rng.normal(size=(4, k1.sum()))
    # starts of the shared cases
    k2 = kind == 2
    seeds = rng.integers(0, 2**31, k2.sum())
    cases = [make_case(pars, int(s), 0) for s in seeds]
    X[:, k2] = np.array([c.x_init for c in cases]).T
    x3_ref[k2] = [c.x3_ref for c in cases]
    d[k2] = [c.d for c in cases]
    # wide box
    k3 = kind == 3
    X[:, k3] = scale[:, None] * rng.uniform(-2, 2, (4, k3.sum()))
    lqr_prev = (rng.uniform(0, 1, n) < 0.5).astype(float)
    omega_m = rng.uniform(-2 * np.pi * 50, 2 * np.pi * 50, n)
    capture_prev = (rng.uniform(0, 1, n) < 0.5).astype(float)
    return [X, d[None, :], x3_ref[None, :], lqr_prev[None, :], omega_m[None, :], capture_prev[None, :]]
