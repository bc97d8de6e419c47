"""Fig. 4 of the paper on the full drive: T_s* steps 0 -> -7.3 Nm at 90 % of u_hat.

The whole cascade (SQTOC + LQR, modulated PTC with MTPA, Kalman filter) on the switched
centre-aligned PWM plant with a 4096-line encoder and 0.05 A current noise; prints the
metrics and writes the figure.

    MPLBACKEND=Agg python examples/fig4_step.py [OUT.png] [--plant drive-avg]
"""

import json
import sys

from tscontrol import DrivePars
from tscontrol.sim.scenarios import run_drive_step


def main(argv):
    out = next((a for a in argv if a.endswith(".png")), "fig4_drive.png")
    plant = "drive-avg" if "--plant" in argv and argv[argv.index("--plant") + 1] == "drive-avg" else "drive-pwm"
    run = run_drive_step(DrivePars(), -7.3, x3_from=0.0, plant=plant, duration=0.025, t_pre=0.002)
    m = run.metrics()
    print(json.dumps({k: m[k] for k in ("time_to_band", "overshoot", "max_i_s_ratio", "max_duty",
                                        "hexagon_violation", "max_T_s_estimation_error")}, indent=2))
    run.plot(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
