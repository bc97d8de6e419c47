"""The comparison harness: outputs, resume, failures on purpose, Dask identity, CLI errors."""

import csv
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time

import pytest

from tscontrol.compare import CompareConfig, run_batch
from tscontrol.compare.evaluate import COLUMNS, TIMING_COLUMNS
from tscontrol.compare.report import write_report
from tscontrol.errors import InputError


def wait_for_rows(csv_path, n, timeout=120):
    """Poll until ``cases.csv`` holds ``n`` finished cases (plus its header)."""
    deadline = time.time() + timeout
    while time.time() < deadline and not (csv_path.exists() and len(csv_path.read_text().splitlines()) >= n + 1):
        time.sleep(0.05)
    return csv_path


def rows_without_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def small_batch(tmp_path_factory):
    out = tmp_path_factory.mktemp("batch")
    res = run_batch(CompareConfig(n_cases=6, seed=3, workers=2), out_dir=out)
    write_report(res)
    return res, out


def test_batch_writes_all_outputs(small_batch):
    res, out = small_batch
    assert [r["index"] for r in res.rows] == list(range(6))
    assert all(r["status"] == "ok" for r in res.rows), [r["error"] for r in res.rows]
    with open(out / "cases.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 and list(rows[0]) == COLUMNS
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["seed"] == 3 and summary["n_cases"] == 6
    assert set(summary["versions"]) >= {"tscontrol", "casadi", "ipopt"}
    assert summary["versions"]["ipopt"] != "unknown"
    assert summary["params_controller"]["J_m"] == pytest.approx(3.265e-3)
    report = (out / "report.md").read_text()
    assert "quasi-optimality gap" in report and "--seed 3" in report
    for png in ("gap_hist.png", "gap_vs_step.png", "worst_case.png"):
        assert (out / png).stat().st_size > 1000
    run_json = json.loads((out / "run.json").read_text())
    assert run_json["batch"]["seed"] == 3


def test_batch_metrics_are_consistent(small_batch):
    res, _ = small_batch
    for r in res.rows:
        assert r["T_opt"] > 0 and math.isfinite(r["time_to_band"])
        # the headline is the settle optimum: it enters the band for good, so it cannot be
        # sooner than the least time to reach the band, and no settling loop beats it
        assert r["opt_source"] == "abstract STPM settle" and r["T_opt"] == r["T_stpm_settle"]
        assert r["T_stpm_settle"] >= r["T_stpm"] - 1e-12
        assert r["gap"] == pytest.approx(r["time_to_band"] / r["T_opt"] - 1)
        assert r["gap_band"] == pytest.approx(r["time_to_band"] / r["T_stpm"] - 1)
        assert r["gap"] <= r["gap_band"] + 1e-12
        # no sampled controller beats the sampled-time limit, which is no faster than the continuous optimum
        assert r["T_sampled"] >= r["T_stpm"] - 1e-9
        assert r["time_to_band"] >= r["T_sampled"] - 1e-9
        assert r["max_x0_ratio"] <= 1 + 1e-9


def test_rerun_of_a_finished_batch_runs_nothing(small_batch):
    res, out = small_batch
    seen = []
    res2 = run_batch(CompareConfig(n_cases=6, seed=3, workers=2), out_dir=out, progress=seen.append)
    assert seen == []
    assert rows_without_timing(res2.rows) == rows_without_timing(res.rows)


def test_only_reruns_single_case_identically(small_batch):
    res, _ = small_batch
    one = run_batch(CompareConfig(n_cases=6, seed=3, workers=1, only=(4,)))
    assert rows_without_timing(one.rows) == rows_without_timing([res.rows[4]])


def test_different_batch_in_same_folder_is_refused(small_batch):
    _, out = small_batch
    with pytest.raises(InputError, match="different batch"):
        run_batch(CompareConfig(n_cases=6, seed=4), out_dir=out)


def test_failures_on_purpose_are_recorded_and_the_batch_goes_on(tmp_path):
    # without the settle optimum and N* a case takes well under a second, far inside the timeout
    cfg = CompareConfig(n_cases=6, seed=3, workers=2, case_timeout=8.0, settle=False, sampled=False,
                        faults={"raise": [1], "kill": [2], "sleep": [3]})
    res = run_batch(cfg, out_dir=tmp_path)
    status = {r["index"]: r["status"] for r in res.rows}
    assert status == {0: "ok", 1: "failed", 2: "worker-died", 3: "timeout", 4: "ok", 5: "ok"}
    assert "InjectedFault" in res.rows[1]["error"]
    assert res.summary["statuses"] == {"ok": 3, "failed": 1, "worker-died": 1, "timeout": 1}
    assert len(res.summary["failures"]) == 3 and "--only 1" in res.summary["failures"][0]["rerun"]


def test_killed_run_resumes_and_loses_nothing(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "tscontrol", "compare", "--cases", "10", "--seed", "5", "--workers", "1",
           "--out", str(out), "--quiet", "--no-plots", "--no-settle"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    csv_path = wait_for_rows(out / "cases.csv", 3)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole run, workers included, dies at once
    proc.wait()
    with open(csv_path) as fh:
        first = [r for r in csv.DictReader(fh)]
    assert 3 <= len(first) < 10
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(int(x["index"]) for x in rows) == list(range(10))
    assert rows[: len(first)] == first  # what was there stays as it was


def test_interrupt_leaves_valid_csv(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "tscontrol", "compare", "--cases", "30", "--seed", "6", "--workers", "1",
           "--out", str(out), "--quiet", "--no-plots", "--no-settle"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv_path = wait_for_rows(out / "cases.csv", 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "resume" in err
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 2 and all(r["status"] == "ok" for r in rows)


def test_dask_cluster_gives_identical_results(tmp_path):
    """The same batch on a Dask cluster and on local worker processes: identical rows (every
    reference but the settle optimum, whose cost is the STPM's, the same code on both).  The local
    batch runs on one worker process (the rows do not depend on the worker count: see
    test_only_reruns_single_case_identically), the cluster on two."""
    distributed = pytest.importorskip("distributed")
    cfg = dict(n_cases=6, seed=3, settle=False)
    res = run_batch(CompareConfig(**cfg, workers=1), out_dir=tmp_path / "local")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        dres = run_batch(CompareConfig(**cfg, scheduler=cluster.scheduler_address), out_dir=tmp_path / "dask")
    assert all(r["status"] == "ok" for r in dres.rows)
    assert rows_without_timing(dres.rows) == rows_without_timing(res.rows)


@pytest.mark.parametrize(
    "args, words",
    [
        (["--mismatch", "1.5"], "mismatch"),
        (["--cases", "0"], "cases"),
        (["--only", "7", "--cases", "5"], "index 7"),
        (["--only", "a,b"], "--only"),
        (["--plant", "moon"], "plant"),
        (["--case-timeout", "-1"], "timeout"),
        (["--scheduler", "tcp://127.0.0.1:1"], "scheduler"),
        (["--commission"], "drive plant"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, args, words, run_main):
    """The first case through a real subprocess (``python -m tscontrol``), the others through
    :func:`tscontrol.cli.main` in this process."""
    argv = ["compare", "--out", str(tmp_path / "o"), "--quiet", *args]
    if args == ["--mismatch", "1.5"]:
        r = subprocess.run([sys.executable, "-m", "tscontrol", *argv], capture_output=True, text=True, timeout=120)
    else:
        r = run_main(*argv)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.stderr


def test_drive_plant_batch_reports_drive_metrics(tmp_path):
    res = run_batch(CompareConfig(n_cases=2, seed=3, plant="drive-avg", workers=1, sampled=False), out_dir=tmp_path)
    for r in res.rows:
        assert r["status"] == "ok", r["error"]
        assert r["opt_source"] == "drive STPM settle" and r["T_opt"] == r["T_stpm_drive_settle"]
        # the abstract model approximates the drive: both optima agree to within 10 %
        assert abs(r["T_stpm_drive"] / r["T_stpm"] - 1) < 0.1
        assert abs(r["T_stpm_drive_settle"] / r["T_stpm_settle"] - 1) < 0.1
        assert r["T_stpm_drive_settle"] >= r["T_stpm_drive"] - 1e-9
        assert 0 < r["max_i_s_ratio"] <= 1 + 1e-6 and r["hexagon_violation"] == 0.0
        assert r["gap"] == pytest.approx(r["time_to_band"] / r["T_stpm_drive_settle"] - 1)
        assert r["gap_band"] == pytest.approx(r["time_to_band"] / r["T_stpm_drive"] - 1)


def test_commissioned_batch_reaches_the_band_that_the_nominal_model_misses(tmp_path):
    """--mismatch 0.2 on the drive: with the nominal model some cases never reach the band in
    80 ms; commissioned first (--commission), every case does, with the parameters found to 2 %.

    The nominal rows are the batch's own cases evaluated in this process by the function the
    batch's workers run (:func:`~tscontrol.compare.evaluate.evaluate_case`, the batch's options),
    without the drive's STPM optimum: the time to the band does not depend on it, and it is
    most of a nominal row's cost.  The commissioned rows are a real batch."""
    from tscontrol import DrivePars
    from tscontrol.cases import generate_cases
    from tscontrol.compare.evaluate import evaluate_case

    cfg = dict(n_cases=3, seed=0, plant="drive-avg", mismatch=0.2, workers=1, sampled=False, settle=False)
    nominal = CompareConfig(**cfg)
    pars = DrivePars()
    options = {"plant": nominal.plant, "duration": nominal.duration, "sampled": nominal.sampled,
               "settle": nominal.settle, "sqtoc": nominal.sqtoc, "stpm_starts": nominal.stpm_starts,
               "faults": nominal.faults, "commission": False, "drive_optimum": False}
    plain = [evaluate_case(c.to_dict(), pars.to_dict(), options)
             for c in generate_cases(pars, nominal.n_cases, nominal.seed, nominal.mismatch)]
    assert all(r["status"] == "ok" for r in plain), [r["error"] for r in plain]
    comm = run_batch(CompareConfig(**cfg, commission=True), out_dir=tmp_path / "comm")
    assert any(not math.isfinite(r["time_to_band"]) for r in plain)
    for r in comm.rows:
        assert r["status"] == "ok", r["error"]
        assert math.isfinite(r["time_to_band"]) and r["gap"] < 0.5
        assert 0 <= r["ident_error_max"] < 0.02 and r["commission_time_s"] > 0
    assert all(r["ident_error_max"] == "" for r in plain)  # not commissioned: empty


def test_compiled_closed_loop_gives_the_rows_of_the_virtual_machine(monkeypatch):
    """Without a mismatch the harness compiles the closed loop once per worker; the rows are those
    of CasADi's virtual machine (``TSCONTROL_JIT=0``), bit for bit, timings aside."""
    from tscontrol import DrivePars
    from tscontrol.cases import generate_cases
    from tscontrol.compare.evaluate import evaluate_case
    from tscontrol.sim import abstract_loop

    pars = DrivePars()
    opts = {"plant": "abstract", "duration": 0.08, "sampled": False, "settle": False}
    cases = generate_cases(pars, 3, seed=11)

    def rows():
        abstract_loop.loop_function.cache_clear()
        abstract_loop.step_function.cache_clear()
        return [evaluate_case(c.to_dict(), pars.to_dict(), opts) for c in cases]

    compiled = rows()
    monkeypatch.setenv("TSCONTROL_JIT", "0")
    vm = rows()
    abstract_loop.loop_function.cache_clear()
    abstract_loop.step_function.cache_clear()
    for a, b in zip(compiled, vm):
        assert a["status"] == b["status"] == "ok"
        assert {k: v for k, v in a.items() if k not in TIMING_COLUMNS} == {k: v for k, v in b.items() if k not in TIMING_COLUMNS}


def test_the_sqtoc_preset_runs_in_the_batch_and_its_rerun_command(tmp_path):
    """`--sqtoc equilibrium`: each row is that preset's closed loop (the same loop run alone),
    not the default's; the preset defines the batch (its key and the printed re-run options;
    the default's key names its preset too, so a folder of the previous default is refused)."""
    from tscontrol import DrivePars
    from tscontrol.cases import generate_cases
    from tscontrol.control.sqtoc import sqtoc_preset
    from tscontrol.sim.abstract_loop import simulate_abstract

    pars = DrivePars()
    cfg = CompareConfig(n_cases=4, seed=3, workers=1, settle=False, sampled=False, sqtoc="equilibrium")
    res = run_batch(cfg, out_dir=tmp_path / "equilibrium")
    for r, c in zip(res.rows, generate_cases(pars, 4, seed=3)):
        assert r["status"] == "ok", r["error"]
        want = simulate_abstract(pars, c, duration=cfg.duration, config=sqtoc_preset("equilibrium")).time_to_band()
        assert r["time_to_band"] == want
    plain = run_batch(dataclasses.replace(cfg, sqtoc="settle"))
    assert [r["time_to_band"] for r in res.rows] != [r["time_to_band"] for r in plain.rows]
    assert cfg.case_options()[-2:] == ["--sqtoc", "equilibrium"] and cfg.batch_key()["sqtoc"] == "equilibrium"
    default = CompareConfig()
    assert "--sqtoc" not in default.case_options() and default.batch_key()["sqtoc"] == "settle"
    with pytest.raises(InputError, match="SQTOC preset"):
        CompareConfig(sqtoc="moon").validate()


def test_a_preset_keeps_the_drives_derived_lqr_tuning():
    """``--sqtoc PRESET`` on a drive plant changes the SQTOC's law, not the drive's tuning: on a
    drive other than Table 1 the LQR keeps its derived hand-back level (it used to fall back to
    Table 1's)."""
    from tscontrol import DrivePars
    from tscontrol.compare.evaluate import preset_controller_config
    from tscontrol.control.sqtoc import SQTOCConfig
    from tscontrol.control.tuning import default_controller_config

    pars = DrivePars(c=800.0)
    tuned = default_controller_config(pars)
    assert tuned.sqtoc.lqr != SQTOCConfig().lqr  # the drive has a derived LQR hand-back level
    for preset in ("equilibrium", "paper"):
        cc = preset_controller_config(pars, preset)
        assert cc.sqtoc.lqr == tuned.sqtoc.lqr and cc.kalman == tuned.kalman and cc.speed == tuned.speed
        assert cc.sqtoc.settle_share == 0.0


def test_the_scheduler_probe_refuses_only_a_dead_address():
    """``compare --scheduler``: a refused port is refused at once (the Dask client would retry for
    10 s), a listening one, or an address of another protocol, is left to the client."""
    import socket

    from tscontrol.commands.compare import check_scheduler

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        check_scheduler(f"tcp://127.0.0.1:{port}")
        check_scheduler(f"127.0.0.1:{port}")
    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        check_scheduler(f"tcp://127.0.0.1:{port}")  # closed now
    check_scheduler("tls://127.0.0.1:1")  # not probed
