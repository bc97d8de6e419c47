"""Fig. 5 of the paper on the full drive: speed start-up to 1000 rpm, reversal, load impact.

The speed PI (pole placement on 1/(J_l s), 8.67 Hz) gives the T_s reference to the SQTOC;
switched PWM plant, 4096-line encoder, 0.05 A current noise.

    MPLBACKEND=Agg python examples/fig5_speed.py [OUT.png] [--plant drive-avg]
"""

import sys

from tscontrol import DrivePars
from tscontrol.sim.scenarios import run_speed_scenario


def main(argv):
    out = next((a for a in argv if a.endswith(".png")), "fig5_drive.png")
    plant = "drive-avg" if "--plant" in argv and argv[argv.index("--plant") + 1] == "drive-avg" else "drive-pwm"
    run = run_speed_scenario(DrivePars(), plant=plant, duration=1.0)
    m = run.metrics()
    for k in ("startup_settling_time", "reversal_settling_time", "load_settling_time", "load_max_speed_deviation",
              "max_i_s_ratio", "hexagon_violation"):
        print(f"{k:<28} {m[k]:.4g}")
    run.plot(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
