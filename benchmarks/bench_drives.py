"""Every drive a user enters: the method over a seeded sweep of plausible drives (issue 16).

Draws ``--drives`` drives (seed ``--seed``) from the ranges a user could plausibly enter
(:func:`draw_drive`): shaft resonance 10-200 Hz, inertia ratio J_l/J_m 0.2-10, p 1-8,
psi_m, L_d, L_q, r_s and J_m log-uniform over a decade around Table 1's, v_dc 300-800 V,
I_max 0.5x-3x the current that makes Table 1's torque limit on the drawn motor, h 25-125 us
(the resonance period is then always more than 8 h).  Each drive either is refused by
:class:`~tscontrol.params.DrivePars` (the reason is tallied) or is measured:

* **STPM**: the abstract STPM (band target) on ``--cases`` cases of
  :func:`tscontrol.cases.generate_cases`; goal: every solution verified;
* **SQTOC gap**: the closed loop on the sampled abstract model on the same cases, time to
  band over the STPM band optimum (reported, median and worst) and over the admissible
  sampled settle optimum (``sampled_limit(target="settle", M=120)``, the reference of issue 12;
  every case, summarised over the sweep); ``--abstract-only`` measures only these two, and
  ``--set FIELD=VALUE`` changes the abstract closed loop's ``SQTOCConfig`` (to compare a change
  of the law in one command);
* **steps**: the deployed loop on ``drive-avg`` (noise ``--step-noise``, default 0.05 A), 0 -> -30 % and 0 ->
  -80 % of the deployed reference limit (Fig. 4-like, from rest; without load the drive
  accelerates, so the run is short enough that the speed stays below half the speed where
  the stator voltage at that torque reaches ``u_hat``; a step for which that leaves less
  than ``1.5 T_opt + 6 ms`` is not measured and counted as such); goals: time to band
  <= 1.5x the STPM settle optimum of that step (reach the band and stay; where the settle NLP
  fails, the band optimum, and the count is printed; the ratio to the band optimum is kept
  beside it), ``|i_s| <= 1.02 I_max``, fewer than 3 LQR exits after the takeover; a step that
  misses the time goal is run again without the current noise (``ratio_noise_free``; the
  summary counts those that meet it there);
* **standstill**: speed mode, zero speed reference, no load, 50 ms, without and with
  current noise (0.05 A); goals after the first 5 ms: ``|T_e| <= 2 % x0_hat``, no
  time-optimal mode, ``|i_s| <= 1.02 I_max``, fewer than 3 LQR exits;
* refused also: drives the deployed cascade cannot hold at rest
  (:func:`tscontrol.sim.scenarios.check_deployable`);
* a drive may be refused for speed mode only (standstill not run, tallied);
* **C build**: the generated controller compiles with the strict flags, on every
  ``--build-every``-th measured drive (0: none).

Prints one line per drive and the table: drives tried, met, refused (by reason), failures
listed by goal.  Every drive other than Table 1 runs with the tuning derived from its
parameters (:func:`tscontrol.control.tuning.default_controller_config`; the line shows the
derived speed PI's ``f_n``).  ``--issue-drives`` instead prints, for Table 1 and the three
drives of issue 16 (c = 800, inertias x2, v_dc = 320 V), the derived tuning and the
standstill (50 ms, no load, zero speed reference) with Table 1's tuning and with the derived
one.  Usage::

    python benchmarks/bench_drives.py [--drives 200] [--seed 0] [--cases 20] [--build-every 10]
                                      [--json FILE] [--step-noise 0.05]
    python benchmarks/bench_drives.py --abstract-only [--set capture_speed_band=False ...]
    python benchmarks/bench_drives.py --issue-drives
    python benchmarks/bench_drives.py --standstill-lines 4096,65536 --only 71,75,170
    python benchmarks/bench_drives.py --drives 100 --json a.json &       # a sweep in two parts
    python benchmarks/bench_drives.py --first 100 --json b.json; python benchmarks/bench_drives.py --summary a.json b.json
    python benchmarks/bench_drives.py --summary a.json b.json --drive-optimum

``--drive-optimum`` judges the measured steps of a sweep's JSON against the full dq drive's
settle optimum as well (:func:`tscontrol.optimal.drive.solve_drive_step`, ``target="settle"``,
where it verifies; solved once per step, about 2 s each, and kept in ``JSON.drive.json``): the
abstract model's slew ``u_hat/tau0`` is not the drive's where the rotor is salient or the
resistance large, so the abstract optimum can be above or below what the drive can do.

The default 200 drives, run in two parts of 100 at the same time on a loaded 2-core machine,
took 2721 s and 2805 s (15 % refused; a measured drive takes 10-60 s, most of it compiling
its loops and, since the derived tuning, deriving it: about 1 s).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import tempfile
import time

import numpy as np

from tscontrol import DrivePars
from tscontrol.cases import generate_cases
from tscontrol.errors import InputError, ParameterError, SolverError
from tscontrol.models.abstract import steady_state
from tscontrol.optimal import sampled_limit
from tscontrol.optimal.stpm import AbstractSTPM
from tscontrol.params import mtpa_currents_for_torque
from tscontrol.control.tuning import derive_tuning
from tscontrol.sim.abstract_loop import simulate_abstract
from tscontrol.sim.scenarios import check_deployable, deployed_reachable_range, run_drive_step, run_speed_scenario

TABLE1 = DrivePars()
STEP_FRACTIONS = (0.3, 0.8)
STEP_GOAL = 1.5
STANDSTILL_TE = 0.02
STANDSTILL_AFTER = 0.005
I_S_GOAL = 1.02
MAX_EXITS = 3
SPEED_FRACTION = 0.5
#: Samples the admissible sampled settle optimum stays in the band (the issue-12 reference).
SETTLE_M = 120


def _logu(rng, lo, hi):
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw_drive(rng) -> dict:
    """One drive's parameters (a dict, validated later by ``DrivePars``)."""
    dec = math.sqrt(10.0)
    f_res = _logu(rng, 10.0, 200.0)
    ratio = _logu(rng, 0.2, 10.0)
    d = {
        "p": int(rng.integers(1, 9)),
        "psi_m": TABLE1.psi_m * _logu(rng, 1 / dec, dec),
        "L_d": TABLE1.L_d * _logu(rng, 1 / dec, dec),
        "L_q": TABLE1.L_q * _logu(rng, 1 / dec, dec),
        "r_s": TABLE1.r_s * _logu(rng, 1 / dec, dec),
        "J_m": TABLE1.J_m * _logu(rng, 1 / dec, dec),
        "v_dc": float(rng.uniform(300.0, 800.0)),
        "h": float(rng.uniform(25e-6, 125e-6)),
    }
    d["J_l"] = ratio * d["J_m"]
    w = 2 * math.pi * f_res
    d["c"] = w**2 * d["J_m"] * d["J_l"] / (d["J_m"] + d["J_l"])
    # the current that makes Table 1's torque limit on this motor (validation-free pars)
    motor = DrivePars.__new__(DrivePars)
    for k, v in {**TABLE1.to_dict(), **d}.items():
        object.__setattr__(motor, k, v)
    i_d, i_q = mtpa_currents_for_torque(motor, TABLE1.abstract.x0_hat)
    d["I_max"] = math.hypot(i_d, i_q) * float(rng.uniform(0.5, 3.0))
    d["f_res"] = f_res
    return d


def _exits_after_takeover(lqr_active) -> int:
    on = np.asarray(lqr_active) > 0.5
    first = np.flatnonzero(on)
    if first.size == 0:
        return 0
    return int(np.sum(on[first[0]:-1] & ~on[first[0] + 1:]))


def _refusal(exc: ParameterError) -> str:
    """A short reason for the tally of refused drives."""
    msg = str(exc)
    for pattern, label in (("plausible range", "outside the plausible range"), ("the ratio", "ratio out of range"),
                           ("negligible", "torque limit negligible against one period's slew"),
                           ("spans only", "resonance period < 8 h")):
        if pattern in msg:
            if pattern == "the ratio":
                return f"{msg.split('the ratio ')[1].split(' =')[0]} {label}"
            return f"{exc.key}: {label}"
    return msg[:70]


def _deploy_refusal(exc: ParameterError) -> str:
    """A short reason for a drive :func:`~tscontrol.sim.scenarios.check_deployable` refuses."""
    msg = str(exc)
    if "PTC misses" in msg:
        return "deployed loop: the PTC misses its one-period torque step"
    if "estimation noise fills" in msg:
        return "deployed loop: estimation noise fills the LQR region"
    if "cannot even be held" in msg:
        return "deployed loop: the resistive drop at I_max takes the whole voltage"
    return "deployed loop: " + msg[:60]


def _goal(failure: str) -> str:
    """The goal a failure line belongs to (its words without the measured numbers)."""
    first, *rest = failure.split()
    return " ".join([first] + [w for w in rest if not any(ch.isdigit() for ch in w) and w != "infx"])


def abstract_gaps(pars: DrivePars, n_cases: int, sqtoc_config=None, stpm=None) -> dict:
    """The STPM (band target) and the SQTOC on the sampled abstract model, on ``n_cases`` cases of
    :func:`~tscontrol.cases.generate_cases`: ``stpm_verified`` (``"k/n"``) and ``stpm_all`` (every
    case verified), the gap to the band optimum (``gap_median``, ``gap_worst``) and to the
    admissible sampled settle optimum (M = 120, an exact LP; ``settle_gaps``, one per case, ``nan``
    where the LP found none).  ``stpm``: the drive's :class:`AbstractSTPM` if the caller has one."""
    stpm = stpm or AbstractSTPM(pars)
    cases = generate_cases(pars, n_cases, seed=0)
    verified, gaps, settle = 0, [], []
    for c in cases:
        try:
            r = stpm.solve(c.x_init, c.x3_ref, c.d, target="band")
        except SolverError:
            r = None
        ok = r is not None and r.success
        verified += ok
        try:
            T_settle = sampled_limit(pars, c.x_init, c.x3_ref, c.d, target="settle", M=SETTLE_M).T
        except SolverError:
            T_settle = math.nan
        T_ref = r.T if ok else T_settle
        if not math.isfinite(T_ref):
            settle.append(math.nan)
            continue
        run = simulate_abstract(pars, c, duration=max(0.03, 8 * T_ref), config=sqtoc_config)
        t = run.time_to_band()
        if ok:
            gaps.append(t / r.T - 1.0)
        settle.append(t / T_settle - 1.0)
    return {"stpm_verified": f"{verified}/{len(cases)}", "stpm_all": verified == len(cases),
            "gap_median": float(np.median(gaps)) if gaps else math.nan,
            "gap_worst": float(np.max(gaps)) if gaps else math.nan, "settle_gaps": settle}


def step_reference(pars: DrivePars, frac: float) -> float:
    """[Nm] The sweep's step reference: ``-frac`` of the deployed reference limit, to 0.1 mNm."""
    return -round(frac * deployed_reachable_range(pars)[1], 4)


def measure(pars: DrivePars, n_cases: int, build: bool, step_noise: float = 0.05, abstract_only: bool = False,
            sqtoc_config=None) -> dict:
    a = pars.abstract
    res = {"fails": []}
    if pars != TABLE1:  # the tuning the scenarios use (tscontrol.control.tuning.default_controller_config)
        tun = derive_tuning(pars)
        res.update(f_n=tun.f_n, f_n_max=tun.f_n_max, sigma_Te=tun.sigma_Te, sigma_Tl_rate=tun.sigma_Tl_rate,
                   noise_level=tun.noise_level, current_filter_gain=tun.current_filter_gain,
                   capture_certified=tun.capture_certified, lqr_damping=tun.lqr_damping,
                   encoder_cycle_level=tun.encoder_cycle_level)
    stpm = AbstractSTPM(pars)
    # 1. STPM and the SQTOC's gaps on the abstract plant
    res.update(abstract_gaps(pars, n_cases, sqtoc_config, stpm))
    if not res["stpm_all"]:
        res["fails"].append("STPM")
    if abstract_only:
        return res
    # 2. deployed steps
    x0 = np.asarray(steady_state(a, 0.0, 0.0), float)
    for frac in STEP_FRACTIONS:
        ref = step_reference(pars, frac)
        # the reference: the settle optimum (reach the band and stay), the point of comparison
        # of issue 16; the band optimum (reach it, may fly through) beside it
        T_band = stpm.solve(x0, ref, 0.0, target="band").T
        try:
            rs = stpm.solve(x0, ref, 0.0, target="settle")
            T_settle = rs.T if rs.success else math.nan
        except SolverError:
            T_settle = math.nan
        T_opt = T_settle if math.isfinite(T_settle) else T_band
        # the whole drive accelerates at p x0_ss/(J_m + J_l) (no load): the run from rest is
        # cut so that |omega| stays below SPEED_FRACTION of the speed where the stator voltage
        # at that torque reaches u_hat
        key = f"step{int(frac * 100)}"
        accel = pars.p * a.sigma * ref / (pars.J_m + pars.J_l)
        i_d, i_q = mtpa_currents_for_torque(pars, a.sigma * ref)
        psi_s = math.hypot(pars.psi_m + pars.L_d * i_d, pars.L_q * i_q)
        duration = min(max(0.03, 8 * T_opt), SPEED_FRACTION * a.u_hat / psi_s / abs(accel))
        if duration < 1.5 * T_opt + 0.006:
            res[key] = {"ratio": math.nan, "not_measured": "voltage limit within the step without load",
                        "T_band": T_band, "T_settle": T_settle}
            res["not_measured"] = res.get("not_measured", 0) + 1
            continue
        run = run_drive_step(pars, ref, duration=duration, noise_std=step_noise)
        # the band around the reference (not run.settle_time(), which is convergence to the run's
        # own final state: a drive that never moves "settles" at once)
        t_settle = run.metrics()["time_to_band"]
        ratio = t_settle / T_opt
        i_s = float(run.i_s.max() / pars.I_max)
        exits = _exits_after_takeover(run["lqr_active"])
        res[key] = {"ratio": ratio, "i_s": i_s, "exits": exits, "duration": duration, "T_band": T_band,
                    "T_settle": T_settle, "ratio_band": t_settle / T_band,
                    "ratio_converge": run.settle_time() / T_opt}
        if not ratio <= STEP_GOAL:
            res["fails"].append(f"{key} time {ratio:.2f}x")
            if step_noise > 0:  # a failed step again without the current noise: the law, or the noise?
                quiet = run_drive_step(pars, ref, duration=duration, noise_std=0.0)
                res[key]["ratio_noise_free"] = quiet.metrics()["time_to_band"] / T_opt
        if i_s > I_S_GOAL:
            res["fails"].append(f"{key} |i_s| {i_s:.3f}")
        if exits >= MAX_EXITS:
            res["fails"].append(f"{key} {exits} LQR exits")
    # 3. standstill (speed mode: the drive may be refused for it, e.g. the speed PI too fast)
    try:
        check_deployable(pars, speed_mode=True)
    except ParameterError as exc:
        res["speed_refused"] = str(exc)
    for noise in (0.0, 0.05) if "speed_refused" not in res else ():
        run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=noise)
        late = run.t >= STANDSTILL_AFTER
        Te = float(np.abs(run.T_e[late]).max() / a.x0_hat)
        tom = int(np.sum(run["sqtoc_mode"][late] != 5))
        i_s = float(run.i_s.max() / pars.I_max)
        exits = _exits_after_takeover(run["lqr_active"])
        key = f"still{'_noise' if noise else ''}"
        res[key] = {"Te_frac": Te, "to_periods": tom, "i_s": i_s, "exits": exits}
        if Te > STANDSTILL_TE:
            res["fails"].append(f"{key} |T_e| {100 * Te:.1f}%")
        if tom:
            res["fails"].append(f"{key} {tom} time-optimal periods")
        if i_s > I_S_GOAL:
            res["fails"].append(f"{key} |i_s| {i_s:.3f}")
        if exits >= MAX_EXITS:
            res["fails"].append(f"{key} {exits} LQR exits")
    # 4. the generated C
    if build:
        from tscontrol.codegen.build import compile_objects
        from tscontrol.codegen.controller import generate_controller

        with tempfile.TemporaryDirectory() as tmp:
            try:
                compile_objects(generate_controller(pars, tmp))
                res["c_build"] = True
            except Exception as exc:  # noqa: BLE001 - reported, not hidden
                res["c_build"] = False
                res["fails"].append(f"C build: {str(exc).splitlines()[0][:60]}")
    return res


ISSUE_DRIVES = {"Table 1": TABLE1, "c = 800": DrivePars(c=800.0), "J_m, J_l x2": TABLE1.scaled(J_m=2.0, J_l=2.0),
                "v_dc = 320 V": DrivePars(v_dc=320.0)}


def _standstill(pars, cc, noise):
    run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=noise, controller_config=cc)
    late = run.t >= STANDSTILL_AFTER
    return int(np.sum(run["sqtoc_mode"][late] != 5)), float(np.abs(run.T_e[late]).max() / pars.abstract.x0_hat)


def issue_drives():
    """The derived tuning of the drives of issue 16 and their standstill with each tuning."""
    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.speed import pi_gains
    from tscontrol.control.tuning import decay_rate, speed_cascade_jacobian

    print("| drive | derived f_n [Hz], zeta | leave_fraction | sigma_Te [Nm], sigma_Tl_rate | slowest decay, Table 1's PI "
          "/ derived [1/s] | standstill, Table 1's tuning: non-LQR periods, max abs(T_e)/x0_hat (0 / 0.05 A) | "
          "derived tuning (0 / 0.05 A) |")
    print("|---|---|---|---|---|---|---|")
    for name, pars in ISSUE_DRIVES.items():
        t = derive_tuning(pars)
        casc = speed_cascade_jacobian(pars, t.config)
        r1 = decay_rate(casc, *pi_gains(pars, ControllerConfig().speed))
        r2 = decay_rate(casc, *pi_gains(pars, t.config.speed))
        cells = []
        for cc in (ControllerConfig(), t.config):
            cells.append(" / ".join(f"{n}, {100 * te:.1f} %" for n, te in (_standstill(pars, cc, v) for v in (0.0, 0.05))))
        print(f"| {name} | {t.f_n:.2f}, {t.zeta:g} | {t.leave_fraction:.3g} | {t.sigma_Te:.3g}, {t.sigma_Tl_rate:.3g} | "
              f"{r1:.1f} / {r2:.1f} | {cells[0]} | {cells[1]} |", flush=True)


def _default_tuning(items):
    """Make ``FIELD=VALUE`` (floats) the defaults of every :class:`TuningConfig` the run derives
    with (the scenarios derive with ``TuningConfig()``); ``ValueError`` names a field that is not one."""
    import dataclasses

    import tscontrol.control.tuning as tuning

    names = {f.name for f in dataclasses.fields(tuning.TuningConfig)}
    changes = {}
    for item in items:
        name, _, value = item.partition("=")
        if name not in names:
            raise ValueError(f"{name!r} is not a field of TuningConfig")
        changes[name] = float(value)
    base = tuning.TuningConfig
    tuning.TuningConfig = lambda **kw: base(**{**changes, **kw})


def drawn_drives(n: int, seed: int = 0) -> dict:
    """``{index: DrivePars}`` of the first ``n`` draws that ``DrivePars`` accepts (the sweep's sequence)."""
    rng = np.random.default_rng(seed)
    out = {}
    for i in range(n):
        d = draw_drive(rng)
        d.pop("f_res")
        try:
            out[i] = DrivePars(**d)
        except ParameterError:
            continue
    return out


def standstill_lines(indices, lines, seed: int = 0):
    """The standstill of the listed drives with other encoders (``--standstill-lines``): for each
    line count (the plant's encoder and the filter's model, the tuning derived again with it),
    max ``|T_e|`` after 5 ms over ``x0_hat`` at rest in speed mode and in torque mode (``x3_ref = 0``),
    without and with 0.05 A of current noise, and how often the encoder's reading changed after
    5 ms of the speed-mode run without noise."""
    import dataclasses

    from tscontrol.control.controller import ControllerConfig
    from tscontrol.control.tuning import default_controller_config
    from tscontrol.sim.plants import PlantConfig

    drives = drawn_drives(max(indices) + 1, seed)
    print("drive | encoder lines | speed mode at rest: max |T_e|/x0_hat, 0 / 0.05 A | torque mode, x3_ref = 0: "
          "0 / 0.05 A | encoder reading changes after 5 ms (speed mode, no noise)")
    print("|".join(["---"] * 5))
    for i in indices:
        pars = drives.get(i)
        if pars is None:
            print(f"#{i} | refused by DrivePars | | |")
            continue
        for n in lines:
            base = ControllerConfig()
            base = dataclasses.replace(base, kalman=dataclasses.replace(base.kalman, encoder_lines=int(n)))
            cells, changes = [], "-"
            try:
                cc = default_controller_config(pars, base)
                plant = PlantConfig(encoder_lines=int(n))
                for mode in ("speed", "torque"):
                    vals = []
                    for noise in (0.0, 0.05):
                        if mode == "speed":
                            run = run_speed_scenario(pars, duration=0.05, omega_ref=0.0, T_load=0.0, noise_std=noise,
                                                     controller_config=cc, plant_config=plant)
                        else:
                            run = run_drive_step(pars, 0.0, duration=0.05, noise_std=noise, controller_config=cc,
                                                 plant_config=plant)
                        late = run.t >= STANDSTILL_AFTER
                        vals.append(f"{100 * np.abs(run.T_e[late]).max() / pars.abstract.x0_hat:.2f} %")
                        if mode == "speed" and noise == 0.0:
                            changes = str(int(np.sum(np.diff(run["theta_enc"][late]) != 0)))
                    cells.append(" / ".join(vals))
            except ParameterError as exc:
                cells = [f"refused: {str(exc)[:60]}", ""]
            print(f"#{i} | {n} | {cells[0]} | {cells[1]} | {changes}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=200, help="drives to draw")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", type=int, default=20, help="abstract cases per drive (STPM, SQTOC gap)")
    ap.add_argument("--build-every", type=int, default=10, help="build the C of every k-th measured drive")
    ap.add_argument("--json", default=None)
    ap.add_argument("--step-noise", type=float, default=0.05, metavar="A",
                    help="phase-current noise of the deployed steps [A rms] (0: tells the current noise's share of a "
                         "step's failure from the loop's)")
    ap.add_argument("--first", type=int, default=0,
                    help="draw the first FIRST drives without measuring them (a sweep in parts)")
    ap.add_argument("--summary", nargs="+", metavar="JSON", help="the table of sweeps written by --json")
    ap.add_argument("--abstract-only", action="store_true",
                    help="measure the STPM and the SQTOC on the abstract plant only (no deployed loop, no C)")
    ap.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="SQTOCConfig fields of the abstract closed loop (e.g. capture_speed_band=False), to "
                         "compare a change in one command")
    ap.add_argument("--issue-drives", action="store_true",
                    help="the derived tuning and the standstill of Table 1 and the drives of issue 16")
    ap.add_argument("--tuning", nargs="+", default=[], metavar="FIELD=VALUE",
                    help="TuningConfig fields of every derived tuning of the run (e.g. uncertified_damping=0), to "
                         "measure a rule's share in one command")
    ap.add_argument("--standstill-lines", metavar="N,N,...", default=None,
                    help="with --only: the standstill of those drives with these encoder line counts")
    ap.add_argument("--only", metavar="I,J,...", default=None, help="drive indices for --standstill-lines")
    ap.add_argument("--drive-optimum", action="store_true",
                    help="with --summary: judge the measured steps against the full drive's settle optimum "
                         "too (DriveSTPM, solved once per step and kept in JSON.drive.json beside each file)")
    args = ap.parse_args()
    if args.tuning:
        _default_tuning(args.tuning)
    if args.standstill_lines:
        if not args.only:
            ap.error("--standstill-lines needs --only")
        standstill_lines([int(v) for v in args.only.split(",")], [int(v) for v in args.standstill_lines.split(",")],
                         args.seed)
        return
    if args.issue_drives:
        issue_drives()
        return
    if args.summary:
        rows = []
        for path in args.summary:
            with open(path) as f:
                part = json.load(f)
            if args.drive_optimum:
                attach_drive_optima(part, path + ".drive.json")
            rows += part
        summary(sorted(rows, key=lambda r: r["i"]), args.build_every, math.nan)
        if args.drive_optimum:
            drive_optimum_summary(rows)
        return
    sqtoc_config = _sqtoc_config(args.set)
    rng = np.random.default_rng(args.seed)
    rows = []
    t_start = time.perf_counter()
    n_measured = 0
    for i in range(args.drives):
        d = draw_drive(rng)
        f_res = d.pop("f_res")
        try:
            pars = DrivePars(**d)
        except ParameterError as exc:
            if i >= args.first:
                rows.append({"i": i, "refused": str(exc), "reason": _refusal(exc), **d})
                print(f"{i:4d} f_res {f_res:6.1f} Hz  refused: {exc}", flush=True)
            continue
        build = args.build_every > 0 and n_measured % args.build_every == 0
        n_measured += 1
        if i < args.first:  # drawn (the same sequence), not measured
            continue
        t0 = time.perf_counter()
        try:
            check_deployable(pars)
        except ParameterError as exc:
            rows.append({"i": i, "refused": str(exc), "reason": _deploy_refusal(exc), **d})
            print(f"{i:4d} f_res {f_res:6.1f} Hz  refused: {exc}", flush=True)
            continue
        try:
            r = measure(pars, args.cases, build, args.step_noise, args.abstract_only, sqtoc_config)
        except Exception as exc:  # noqa: BLE001 - an error is a failure of that drive, listed
            r = {"fails": [f"error {type(exc).__name__}: {str(exc)[:80]}"]}
        r.update(i=i, f_res=f_res, seconds=time.perf_counter() - t0, **d)
        rows.append(r)
        s30, s80 = r.get("step30", {}), r.get("step80", {})
        st, stn = r.get("still", {}), r.get("still_noise", {})
        sg = np.asarray(r.get("settle_gaps", [math.nan]), float)
        sg_med, sg_max = (f(sg) if np.isfinite(sg).any() else math.nan for f in (np.nanmedian, np.nanmax))
        print(f"{i:4d} f_res {f_res:6.1f} Hz  STPM {r.get('stpm_verified', '-'):>5}  gap med/worst "
              f"{100 * r.get('gap_median', math.nan):5.1f}/{100 * r.get('gap_worst', math.nan):5.1f} %  "
              f"settle gap {100 * sg_med:5.1f}/{100 * sg_max:5.1f} %  "
              f"steps {s30.get('ratio', math.nan):4.2f}x {s80.get('ratio', math.nan):4.2f}x  still |T_e| "
              f"{100 * st.get('Te_frac', math.nan):4.1f}/{100 * stn.get('Te_frac', math.nan):4.1f} %  "
              f"f_n {r.get('f_n', math.nan):5.2f} Hz  "
              f"{'C ok' if r.get('c_build') else ('C FAIL' if 'c_build' in r else '    ')}  "
              f"{'met' if not r['fails'] else 'FAIL: ' + '; '.join(r['fails'])}  ({r['seconds']:.0f} s)", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, default=float)
    summary(rows, args.build_every, time.perf_counter() - t_start, args.seed)


def _sqtoc_config(settings):
    """The default :class:`~tscontrol.control.sqtoc.SQTOCConfig` with ``FIELD=VALUE`` changes (or
    ``None``), parsed as ``bench_sqtoc_gap.py --set`` parses them."""
    if not settings:
        return None
    import dataclasses

    from bench_sqtoc_gap import sqtoc_changes
    from tscontrol.control.sqtoc import SQTOCConfig

    try:
        return dataclasses.replace(SQTOCConfig(), **sqtoc_changes(settings))
    except ValueError as exc:
        raise SystemExit(f"bench_drives: --set: {exc}") from None


def _row_pars(row) -> DrivePars:
    """The drive of a sweep's row (each row carries the drawn ``DrivePars`` fields)."""
    return DrivePars(**{f.name: row[f.name] for f in dataclasses.fields(DrivePars) if f.name in row})


def x2_band_ratio(pars: DrivePars) -> float:
    """``w2/(k1 sigma w3)``: the ``x2`` band in ``x3`` units
    (:func:`tscontrol.control.sqtoc.speed_halfwidth`) over the ``x3`` band (below 1 the ``x2``
    band binds the settle capture, :func:`tscontrol.control.sqtoc.settle_halfwidth`; Table 1: 5.2)."""
    from tscontrol.control.sqtoc import speed_halfwidth
    from tscontrol.targets import band_halfwidth

    return float(speed_halfwidth(pars) / band_halfwidth(pars)[3])


def _abstract_line(rows, label):
    """One summary line of the abstract SQTOC's settle gaps over ``rows``."""
    sg = np.array([g for r in rows for g in r.get("settle_gaps", [])], float)
    if not sg.size:
        return
    fin = sg[np.isfinite(sg)]
    meds = np.array([np.nanmedian(r["settle_gaps"]) for r in rows
                     if np.isfinite(np.asarray(r.get("settle_gaps", []), float)).any()])
    print(f"  SQTOC on the abstract plant vs the admissible sampled settle optimum (M = {SETTLE_M}), {label}"
          f"{fin.size} cases of {len(meds)} drives: mean {100 * np.mean(fin):.2f} %, median "
          f"{100 * np.median(fin):.2f} %, p95 {100 * np.percentile(fin, 95):.1f} %, worst {100 * fin.max():.0f} %; "
          f"over 50 %: {int(np.sum(fin > 0.5))}; "
          f"drives whose median is within 5 %: {int(np.sum(meds <= 0.05))}, p90 of the drives' medians "
          f"{100 * np.percentile(meds, 90):.1f} %; no settle optimum: {int(np.sum(~np.isfinite(sg)))}")


def attach_drive_optima(rows, cache_path):
    """``T_drive_settle`` [s] of every measured step of ``rows``: the full dq drive's settle optimum
    (:func:`tscontrol.optimal.drive.solve_drive_step`, ``target="settle"``; NaN where no start
    verifies), from ``cache_path`` or solved and written there."""
    from tscontrol.optimal.drive import solve_drive_step

    try:
        with open(cache_path) as f:
            cache = json.load(f)
    except FileNotFoundError:
        cache = {}
    for r in rows:
        if "refused" in r:
            continue
        for key in ("step30", "step80"):
            st = r.get(key)
            if not st or "not_measured" in st:
                continue
            k = f"{r['i']}:{key}"
            if k not in cache:
                pars = _row_pars(r)
                ref = step_reference(pars, int(key[4:]) / 100)
                try:
                    res = solve_drive_step(pars, ref, target="settle")
                    cache[k] = res.T if res.success else math.nan
                except (SolverError, InputError):  # no verified start, or a target the drive refuses
                    cache[k] = math.nan
                print(f"  drive settle optimum #{k}: {cache[k]:.6g} s", flush=True)
                with open(cache_path, "w") as f:
                    json.dump(cache, f, default=float)
            st["T_drive_settle"] = cache[k]


def drive_optimum_summary(rows):
    """The steps against the full drive's settle optimum (:func:`attach_drive_optima`) where it
    verifies, against the abstract one elsewhere; and the drives that meet every goal so judged."""
    measured = [r for r in rows if "refused" not in r]
    steps, verified, within = 0, 0, 0
    met = 0
    for r in measured:
        other = [f for f in r["fails"] if not f.startswith("step")]
        ok_steps = True
        for key in ("step30", "step80"):
            st = r.get(key)
            if not st or "not_measured" in st:
                continue
            steps += 1
            T_abs = st["T_settle"] if math.isfinite(st["T_settle"]) else st["T_band"]
            t_run = st["ratio"] * T_abs
            T_drv = st.get("T_drive_settle", math.nan)
            verified += math.isfinite(T_drv)
            ratio = t_run / (T_drv if math.isfinite(T_drv) else T_abs)
            within += ratio <= STEP_GOAL
            ok_steps &= ratio <= STEP_GOAL and not any(f.startswith(key) and "time" not in f for f in r["fails"])
        met += ok_steps and not other
    print(f"  against the full drive's settle optimum (DriveSTPM, verified on {verified} of {steps} steps; the "
          f"abstract one elsewhere): steps within {STEP_GOAL}x {within}/{steps}; drives meeting every goal {met}")


def summary(rows, build_every, seconds, seed=None):
    """The table of a sweep (``rows``: one dict per drive, as ``--json`` writes them)."""
    refused = collections.Counter(r.get("reason", r["refused"][:70]) for r in rows if "refused" in r)
    measured = [r for r in rows if "refused" not in r]
    met = [r for r in measured if not r["fails"]]
    abstract_only = bool(measured) and not any("step30" in r or "still" in r for r in measured)
    print()
    print(f"drives tried {len(rows)}" + (f" (seed {seed})" if seed is not None else "") +
          f", refused {sum(refused.values())}, measured {len(measured)}, " +
          ("abstract plant only (the deployed loop's goals not measured)" if abstract_only else
           f"met every goal {len(met)}, failed {len(measured) - len(met)}") + f"  ({seconds:.0f} s)")
    for reason, n in refused.most_common():
        print(f"  refused {n:3d}: {reason}")
    goals = collections.Counter(_goal(f) for r in measured for f in r["fails"])
    for goal, n in goals.most_common():
        print(f"  failed  {n:3d}: {goal}")
    stpm_ok = [r for r in measured if "stpm_verified" in r and r["stpm_verified"].split("/")[0] == r["stpm_verified"].split("/")[1]]
    print(f"  STPM verified on every case: {len(stpm_ok)}/{len(measured)}")
    _abstract_line(measured, "")
    # the drives whose x2 band binds the capture (x2_band_ratio below 1.5) apart
    narrow = [r for r in measured if r.get("settle_gaps")
              and x2_band_ratio(_row_pars(r)) < 1.5]
    if narrow:
        _abstract_line(narrow, "drives whose x2 band is below 1.5 x3 bands (w2/(k1 sigma) < 1.5 w3): ")
        failed = [r for r in narrow if r["fails"]]
        print(f"    of them failing a deployed goal: {len(failed)}")
    for key in ("step30", "step80"):
        runs = [r[key] for r in measured if key in r and "not_measured" not in r[key]]
        ok = [x for x in runs if x["ratio"] <= STEP_GOAL]
        print(f"  {key}: within {STEP_GOAL}x the settle optimum {len(ok)}/{len(runs)} measured" +
              (f" (the band optimum: {sum(x['ratio_band'] <= STEP_GOAL for x in runs)})" if all('ratio_band' in x for x in runs) else ""))
    failed_steps = [r[k] for r in measured for k in ("step30", "step80")
                    if k in r and "ratio_noise_free" in r[k]]
    if failed_steps:
        quiet = sum(x["ratio_noise_free"] <= STEP_GOAL for x in failed_steps)
        print(f"  failed steps run again without the current noise: {quiet} of {len(failed_steps)} meet "
              f"{STEP_GOAL}x there (the current noise makes them miss, not the loop without it)")
    steps = [r[k] for r in measured for k in ("step30", "step80") if k in r and "T_settle" in r[k]]
    if steps:
        no_settle = sum(not math.isfinite(x["T_settle"]) for x in steps)
        inverted = sum(x["T_settle"] < x["T_band"] * (1 - 1e-6) for x in steps)
        print(f"  step references: settle optimum failed on {no_settle} of {len(steps)} steps (judged against the band "
              f"optimum there); settle optimum below the band optimum on {inverted} (the band NLP's local optimum)")
    for key in ("still", "still_noise"):
        runs = [r[key] for r in measured if key in r]
        ok = [x for x in runs if x["Te_frac"] <= STANDSTILL_TE and not x["to_periods"] and x["i_s"] <= I_S_GOAL
              and x["exits"] < MAX_EXITS]
        print(f"  {key}: every standstill goal {len(ok)}/{len(runs)} run")
    i_s = [(max(r.get(k, {}).get("i_s", 0.0) for k in ("step30", "step80", "still", "still_noise")), r["i"])
           for r in measured]
    if i_s:
        worst = max(i_s)
        print(f"  max |i_s|/I_max {worst[0]:.3f} (drive #{worst[1]}); over {I_S_GOAL}: "
              f"{sum(v > I_S_GOAL for v, _ in i_s)}")
    speed_ref = [r for r in measured if "speed_refused" in r]
    print(f"  speed mode refused (standstill not run): {len(speed_ref)}" +
          "".join(f"\n    #{r['i']}: {r['speed_refused'][:110]}" for r in speed_ref))
    print(f"  steps not measured (voltage limit within the step, no load): "
          f"{sum(r.get('not_measured', 0) for r in measured)}")
    built = [r for r in measured if "c_build" in r]
    print(f"  C built {sum(r['c_build'] for r in built)}/{len(built)} (every {build_every}th measured drive)")
    print("  failures: " + (", ".join(f"#{r['i']}" for r in measured if r["fails"]) or "none"))
    for r in measured:
        if r["fails"]:
            print(f"    #{r['i']}: " + "; ".join(_failure_figure(r, f) for f in r["fails"]))


def _failure_figure(row, failure: str) -> str:
    """A failure of ``row`` with its figure: a step's time over its settle optimum (without the
    current noise in brackets, where the sweep ran the step again), a standstill's peak torque."""
    key = failure.split()[0]
    if key in ("step30", "step80") and " time " in failure:
        st = row[key]
        quiet = st.get("ratio_noise_free")
        return f"{key[4:]} % step {st['ratio']:.2f}x" + (f" ({quiet:.2f}x without noise)" if quiet is not None else "")
    if key in ("still", "still_noise") and "|T_e|" in failure:
        noise = " with noise" if key == "still_noise" else ""
        return f"standstill{noise} |T_e| {100 * row[key]['Te_frac']:.2f} % of x0_hat"
    return failure


if __name__ == "__main__":
    main()
