"""Mutation smoke check: does the test suite kill a short list of known bugs?

Each mutant is one small deliberate bug (a sign, a constant, a bound, a limit, a literal of
the generated C) in one core module.  The script copies the repository to a temporary
directory (the working tree is never touched), runs the unmutated copy's selected tests
once as a baseline, then for each mutant applies it to the copy, runs the test files that
cover that module, and restores the file.  A mutant is *killed* when pytest fails (exit
1, or 2 for a collection error); it *survives* when the tests pass or none ran (exit 5).

Run on demand, not in CI (14 mutants and their baselines: 330-410 s on a shared 2-core machine)::

    python tests/mutation_smoke.py            # all mutants, table and kill rate
    python tests/mutation_smoke.py --list     # the mutants and their tests
    python tests/mutation_smoke.py --only sqtoc-eq46-cut --only ptc-current-limit

Exit status 0 if every mutant is killed, 1 if one survives (or no longer applies: its
anchor text changed), 2 if the baseline fails.  The file name does not match pytest's
``test_*.py``, so the suite never collects it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutant:
    """One bug: ``old`` (must occur exactly once in ``path``) replaced by ``new``."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple
    why: str


MUTANTS = (
    Mutant(
        "sqtoc-sign",
        "tscontrol/control/sqtoc.py",
        "x3t = x[3] + (x0t - x[0]) / ap.sigma - (x1t - x[1]) / (ap.k1 * ap.sigma)",
        "x3t = x[3] + (x0t - x[0]) / ap.sigma + (x1t - x[1]) / (ap.k1 * ap.sigma)",
        ("tests/test_sqtoc.py",),
        "sign of x1 in the x3 prediction of eq. (18)",
    ),
    Mutant(
        "sqtoc-eq46-cut",
        "tscontrol/control/sqtoc.py",
        "t_r = ca.fmin(phi_land / ap.omega_c, t_c)",
        "t_r = phi_land / ap.omega_c",
        ("tests/test_sqtoc.py",),
        "the rollback is never cut at the torque limit, eq. (46) (issue 18)",
    ),
    Mutant(
        "kalman-R",
        "tscontrol/control/kalman.py",
        "R = cfg.r_scale * q**2 / 12.0",
        "R = cfg.r_scale * q**2 / 1.2",
        ("tests/test_kalman.py",),
        "encoder quantisation variance q^2/12 off by 10",
    ),
    Mutant(
        "kalman-Q-load",
        "tscontrol/control/kalman.py",
        "Q[4, 4] += cfg.sigma_Tl_rate**2 * h",
        "Q[4, 4] += cfg.sigma_Tl_rate**2 * h * 1e-6",
        ("tests/test_kalman.py",),
        "load-torque process noise 1e-6 of its value (the filter stops tracking the load)",
    ),
    Mutant(
        "stpm-bound",
        "tscontrol/optimal/stpm.py",
        "path_ub=[a.x0_hat],",
        "path_ub=[1.05 * a.x0_hat],",
        ("tests/test_stpm.py",),
        "upper torque bound |x0| <= x0_hat loosened by 5 %",
    ),
    Mutant(
        "stpm-always-fails",
        "tscontrol/optimal/stpm.py",
        "        x_init = self._check(x_init, x3_ref, d, target)\n        x_ss = self.am.x_ss(x3_ref, d)\n"
        "        u_hat = self.a.u_hat\n",
        "        x_init = self._check(x_init, x3_ref, d, target)\n"
        "        raise SolverError('mutant', status='Infeasible_Problem_Detected')\n",
        ("tests/test_properties.py", "-k", "stpm"),
        "solve() raises SolverError on every valid case (issue 18)",
    ),
    Mutant(
        "ptc-current-limit",
        "tscontrol/control/ptc.py",
        "over = n_cand > I_lim",
        "over = n_cand > 1.1 * I_lim",
        ("tests/test_ptc.py",),
        "the current limit acts 10 % above I_lim",
    ),
    Mutant(
        "ptc-torque-limit",
        "tscontrol/control/ptc.py",
        "T_ref = ca.fmin(ca.fmax(T_e_ref, -T_max), T_max)",
        "T_ref = ca.fmin(ca.fmax(T_e_ref, -1.2 * T_max), 1.2 * T_max)",
        ("tests/test_ptc.py",),
        "the torque reference is clipped at 1.2 T_max",
    ),
    Mutant(
        "c-literals-6-digits",
        "tscontrol/codegen.py",
        "    text = _mark_unused_parameters(text)\n    if float_type:",
        "    text = _mark_unused_parameters(text)\n"
        "    text = re.sub(r'(\\d\\.\\d{5})\\d{11}(e[+-]\\d+)', r'\\1\\2', text)\n    if float_type:",
        ("tests/test_codegen.py", "tests/test_codegen_controller.py", "-k", "equivalence"),
        "post-processing truncates every literal of the generated C to 6 digits",
    ),
    Mutant(
        "c-float-literals-4-digits",
        "tscontrol/codegen.py",
        "            v = float(tok)\n",
        "            v = float(tok)\n            tok = f'{v:.4g}'\n"
        "            tok += '' if ('.' in tok or 'e' in tok) else '.0'\n",
        ("tests/test_codegen_controller.py", "-k", "float and (equivalence or closed_loop)"),
        "float post-processing rounds every literal to 4 significant digits (issue 18)",
    ),
    Mutant(
        "overshoot-zero",
        "tscontrol/sim/abstract_loop.py",
        "        return float(max(0.0, np.max(np.sign(step) * (self.x[:, 3] - self.x3_ref))))",
        "        return 0.0",
        ("tests/test_abstract_loop.py",),
        "overshoot() always 0 (issue 18)",
    ),
    Mutant(
        "encoder-offset-ignored",
        "tscontrol/sim/plants.py",
        "theta_mech = (x[3] - float(cfg.encoder_offset)) / P.p",
        "theta_mech = x[3] / P.p",
        ("tests/test_drive_step_scenario.py", "-k", "encoder"),
        "the plant ignores the encoder offset; with controller-offset-ignored: both do (issue 18)",
    ),
    Mutant(
        "controller-offset-ignored",
        "tscontrol/control/controller.py",
        "theta_meas = wrap(pars.p * (theta_enc + math.pi / lines) + float(cfg.encoder_offset))",
        "theta_meas = wrap(pars.p * (theta_enc + math.pi / lines))",
        ("tests/test_drive_step_scenario.py", "-k", "encoder"),
        "the controller ignores its encoder offset",
    ),
    Mutant(
        "controller-import-broken",
        "tscontrol/control/controller.py",
        "from __future__ import annotations\n",
        "from __future__ import annotations\nimport tscontrol._no_such_module  # noqa\n",
        ("tests/test_codegen_controller.py",),
        "a broken import in controller.py (was 18 skips and exit 5; issue 18)",
    ),
)

# applied together with the mutant of the same key (a bug in two places at once)
COMBINED = {"encoder-offset-ignored": ("controller-offset-ignored",)}

IGNORE = shutil.ignore_patterns(
    ".git", ".venv", "__pycache__", ".hypothesis", ".pytest_cache", ".benchmarks", "build", "dist",
    "*.egg-info", "out", "compare-out", "*.so", "*.o", "*.png",
)
PYTEST = ("-x", "-q", "-p", "no:cacheprovider", "--hypothesis-seed=0")


def _env(root: Path, cache: Path) -> dict:
    env = dict(os.environ)
    env.update(PYTHONPATH=str(root), TSCONTROL_CACHE=str(cache), MPLBACKEND="Agg", PYTHONDONTWRITEBYTECODE="1")
    return env


def _pytest(root: Path, env: dict, tests: tuple, timeout: float) -> tuple[int, float, str]:
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", *PYTEST, *tests], cwd=root, env=env,
                              capture_output=True, text=True, timeout=timeout)
        rc, out = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired:
        rc, out = -1, "timeout"
    return rc, time.perf_counter() - t0, out


def _apply(root: Path, m: Mutant) -> str | None:
    """Apply ``m`` in ``root``; return the original text, or None if the anchor is not unique."""
    f = root / m.path
    text = f.read_text()
    if text.count(m.old) != 1:
        return None
    f.write_text(text.replace(m.old, m.new))
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--only", action="append", default=[], metavar="NAME", help="run only this mutant (repeatable)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the run of the unmutated tests")
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per pytest run (default 300)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print pytest's output of each run")
    args = ap.parse_args(argv)

    by_name = {m.name: m for m in MUTANTS}
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:26s} {m.path:32s} {' '.join(m.tests)}\n{'':26s} {m.why}")
        return 0
    unknown = [n for n in args.only if n not in by_name]
    if unknown:
        print(f"mutation_smoke: unknown mutant(s) {', '.join(unknown)}; see --list", file=sys.stderr)
        return 2
    chosen = [by_name[n] for n in args.only] if args.only else list(MUTANTS)

    tmp = Path(tempfile.mkdtemp(prefix="tscontrol-mutants-"))
    root, cache = tmp / "repo", tmp / "cache"
    t_all = time.perf_counter()
    try:
        shutil.copytree(REPO, root, ignore=IGNORE)
        env = _env(root, cache)
        where = subprocess.run([sys.executable, "-c", "import tscontrol; print(tscontrol.__file__)"], cwd=root,
                               env=env, capture_output=True, text=True).stdout.strip()
        if not where.startswith(str(root)):
            print(f"mutation_smoke: the copy's tscontrol is not the one imported ({where!r})", file=sys.stderr)
            return 2
        print(f"copy of {REPO.name} in a temporary directory; {len(chosen)} mutants")

        if not args.no_baseline:
            for tests in dict.fromkeys(m.tests for m in chosen):
                rc, dt, out = _pytest(root, env, tests, args.timeout)
                print(f"baseline {' '.join(tests)}: {'passed' if rc == 0 else f'FAILED (exit {rc})'} in {dt:.0f} s")
                if rc != 0:
                    print(out[-3000:])
                    print("mutation_smoke: the unmutated tests fail; fix that first", file=sys.stderr)
                    return 2

        rows = []
        for m in chosen:
            group = [m] + [by_name[n] for n in COMBINED.get(m.name, ())]
            saved = []
            for g in group:
                orig = _apply(root, g)
                if orig is None:
                    break
                saved.append((g, orig))
            if len(saved) != len(group):
                result, dt = "STALE (anchor not found once)", 0.0
            else:
                rc, dt, out = _pytest(root, env, m.tests, args.timeout)
                result = {0: "SURVIVED", 5: "SURVIVED (no test ran)", -1: "killed (timeout)",
                          1: "killed", 2: "killed (collection error)"}.get(rc, f"error (exit {rc})")
                if args.verbose:
                    print(out[-3000:])
            for g, orig in reversed(saved):
                (root / g.path).write_text(orig)
            rows.append((m, result, dt))
            print(f"  {m.name:26s} {result:30s} {dt:6.0f} s", flush=True)
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)

    killed = sum(r.startswith("killed") for _, r, _ in rows)
    print()
    print("| mutant | module | tests | result | s |")
    print("|---|---|---|---|---|")
    for m, r, dt in rows:
        tag = " + " + ", ".join(COMBINED[m.name]) if m.name in COMBINED else ""
        print(f"| {m.name}{tag} | {m.path} | {' '.join(m.tests)} | {r} | {dt:.0f} |")
    print(f"\nkill rate {killed}/{len(rows)} = {100 * killed / max(len(rows), 1):.0f} % "
          f"(total {time.perf_counter() - t_all:.0f} s)")
    return 0 if killed == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
