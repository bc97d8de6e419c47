"""Speed of the compiled SQTOC closed loop on the sampled abstract model.

One simulated second (about 21,700 periods of h = 46.088 us) of the Fig. 4 step, with the
loop Function built once (``mapaccum`` of one controller + plant step) and called again;
the SX virtual machine and the gcc-compiled step (CasADi JIT).  Goal: <= 0.1 s.

    python benchmarks/bench_abstract_loop.py
"""

import time

from tscontrol import DrivePars
from tscontrol.cases import step_case
from tscontrol.sim.abstract_loop import have_compiler, simulate_abstract


def bench(jit, repeat=5):
    pars = DrivePars()
    case = step_case(pars, -7.3, 0.0)
    t0 = time.perf_counter()
    run = simulate_abstract(pars, case, duration=1.0, jit=jit)
    build = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        run = simulate_abstract(pars, case, duration=1.0, jit=jit)
        best = min(best, time.perf_counter() - t0)
    return build, best, len(run.mode)


def main():
    print("| loop | periods | first call (build) [s] | per simulated second [s] | per period [us] |")
    print("|---|---|---|---|---|")
    for jit in ([False, True] if have_compiler() else [False]):
        build, best, n = bench(jit)
        name = "gcc JIT step + mapaccum" if jit else "SX VM step + mapaccum"
        print(f"| {name} | {n} | {build:.3f} | {best:.4f} | {best / n * 1e6:.2f} |")


if __name__ == "__main__":
    main()
