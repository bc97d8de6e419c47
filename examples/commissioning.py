"""Commission a drive that is not what the model says, then run the Fig. 4 step on it.

The "rig" is the toolbox's average-inverter drive with J_m 20 % low, c 20 % high, L_q 20 %
high and psi_m 10 % low.  The default controller on the nominal model drives the Fig. 4
step (0 -> -7.3 Nm) into a slow residual shaft oscillation, because its Kalman filter's model
is wrong.  After :func:`tscontrol.sim.commissioning.commission` (1 s of drive time) the same
controller on the identified parameters settles as on a nominal plant.  Prints the
identification and both runs' figures, and writes the T_s traces.

    MPLBACKEND=Agg python examples/commissioning.py [OUT.png]
"""

import json
import sys

import numpy as np

from tscontrol import DrivePars
from tscontrol.sim.commissioning import commission
from tscontrol.sim.scenarios import run_drive_step
from tscontrol.targets import band_halfwidth


def main(argv):
    out = next((a for a in argv if a.endswith(".png")), "commissioning.png")
    model = DrivePars()
    rig = model.scaled(J_m=0.8, c=1.2, L_q=1.2, psi_m=0.9)
    res = commission(model, rig)
    before = run_drive_step(model, -7.3, plant_pars=rig, duration=0.05, t_pre=0.002)
    after = run_drive_step(res.pars, -7.3, plant_pars=rig, duration=0.05, t_pre=0.002,
                           controller_config=res.controller_config)
    report = {
        "identification_error_percent": {k: round(100 * v, 3) for k, v in res.errors(rig).items()},
        "current_filter_gain": res.controller_config.current_filter_gain,
        "encoder_lines": res.encoder_lines,
    }
    for name, run in (("nominal_model", before), ("identified_model", after)):
        m = run.metrics()
        report[name] = {"settle_time_ms": round(1e3 * run.settle_time(), 3),
                        "time_to_band_ms": round(1e3 * m["time_to_band"], 3),
                        "final_T_s_error_Nm": round(abs(float(np.mean(run["T_s"][-100:])) + 7.3), 4),
                        "max_i_s_ratio": round(m["max_i_s_ratio"], 4)}
    print(json.dumps(report, indent=2))

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(1e3 * before.t, before["T_s"], label="nominal model")
    ax.plot(1e3 * after.t, after["T_s"], label="identified at commissioning")
    hw = band_halfwidth(model)[3]
    ax.axhspan(-7.3 - hw, -7.3 + hw, color="0.85", label="1 % band")
    ax.set_xlabel("t [ms]")
    ax.set_ylabel("T_s [Nm]")
    ax.set_title("Fig. 4 step on a drive off in J_m, c, L_q, psi_m")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
