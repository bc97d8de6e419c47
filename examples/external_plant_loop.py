"""The Controller object driving a plant that is not the toolbox's own.

A hand-written plant (forward-Euler dq model of the PMSM and the two-mass shaft, 10
sub-steps a period, a 2048-line encoder, its own noise) in a plain Python loop: the
controller sees only what an inverter's interrupt has (phase currents, encoder angle, dc
link) and returns duty cycles for the next period.

    python examples/external_plant_loop.py
"""

import numpy as np

from tscontrol import DrivePars
from tscontrol.control.controller import Controller

pars = DrivePars()
ctrl = Controller(pars, mode="torque")  # ref = T_s* [Nm]
rng = np.random.default_rng(1)

# --- somebody else's plant: state i_d, i_q, w_m, th_m, T_s, w_l (electrical units)
x = np.zeros(6)
p, r, psi, Ld, Lq, Jm, Jl, c = pars.p, pars.r_s, pars.psi_m, pars.L_d, pars.L_q, pars.J_m, pars.J_l, pars.c


def plant_period(x, duty, v_dc, n=10):
    v_ab = 2 / 3 * v_dc * np.array([duty[0] - 0.5 * duty[1] - 0.5 * duty[2], np.sqrt(3) / 2 * (duty[1] - duty[2])])
    for _ in range(n):
        i_d, i_q, w, th, T_s, w_l = x
        v_d = np.cos(th) * v_ab[0] + np.sin(th) * v_ab[1]
        v_q = -np.sin(th) * v_ab[0] + np.cos(th) * v_ab[1]
        T_e = 1.5 * p * (psi * i_q + (Ld - Lq) * i_d * i_q)
        dx = [(v_d - r * i_d + w * Lq * i_q) / Ld, (v_q - r * i_q - w * (Ld * i_d + psi)) / Lq,
              p / Jm * (T_e - T_s), w, c / p * (w - w_l), p / Jl * T_s]
        x = x + pars.h / n * np.array(dx)
    return x


duty_loaded = np.full(3, 0.5)
log = []
for k in range(1500):  # 69 ms
    c_, s_ = np.cos(x[3]), np.sin(x[3])
    i_al, i_be = c_ * x[0] - s_ * x[1], s_ * x[0] + c_ * x[1]
    i_abc = np.array([i_al, -0.5 * i_al + np.sqrt(3) / 2 * i_be, -0.5 * i_al - np.sqrt(3) / 2 * i_be])
    i_abc += rng.normal(0, 0.03, 3)
    counts = np.floor((x[3] / p) % (2 * np.pi) / (2 * np.pi) * 2048)
    theta_enc = counts * 2 * np.pi / 2048  # a 2048-line encoder: the controller was told 4096 (a mismatch)
    T_s_ref = -7.3 if k >= 100 else 0.0
    duty_next = ctrl.step(i_abc, theta_enc, 560.0, T_s_ref)  # computed during this period ...
    x = plant_period(x, duty_loaded, 560.0)
    duty_loaded = duty_next  # ... and loaded at the next period boundary
    log.append((k * pars.h, x[4], ctrl.diag["T_s_hat"], ctrl.diag["T_e_ref"]))

log = np.array(log)
print(f"T_s after the step: mean {log[-300:, 1].mean():.3f} Nm (reference -7.3), "
      f"estimate error {np.abs(log[-300:, 2] - log[-300:, 1]).max():.3f} Nm")
