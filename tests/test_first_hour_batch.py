"""The batch folder of ``tscontrol compare`` (issue 17): re-run commands, identity, lock, --only, interrupts."""

import csv
import json
import shlex
import signal
import socket
import subprocess
import sys
import time

import pytest

from tscontrol.cli import main
from tscontrol.compare.evaluate import TIMING_COLUMNS
from tscontrol.params import DrivePars


def csv_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def untimed(row):
    return {k: v for k, v in row.items() if k not in TIMING_COLUMNS}


def compare_cmd(*args):
    return [sys.executable, "-m", "tscontrol", "compare", "--quiet", *args]


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """3 cases on other parameters, with mismatch and non-default options that define the rows."""
    tmp = tmp_path_factory.mktemp("fh-batch")
    pfile = tmp / "mine.toml"
    DrivePars().replace(J_l=0.9 * DrivePars().J_l).to_toml(pfile)
    out = tmp / "batch"
    argv = ["compare", "--quiet", "--cases", "3", "--seed", "2", "--mismatch", "0.1", "--duration", "0.05",
            "--no-sampled", "--no-settle", "--workers", "1", "--params", str(pfile), "--out", str(out)]
    assert main(argv) == 0
    return out, pfile, argv


def test_printed_rerun_command_reproduces_the_row_and_leaves_the_batch_alone(batch, capsys):
    out, pfile, _ = batch
    summary = json.loads((out / "summary.json").read_text())
    before = {n: (out / n).read_bytes() for n in ("cases.csv", "summary.json", "report.md")}
    w = summary["worst_cases"][0]
    words = shlex.split(w["rerun"])
    assert words[:2] == ["tscontrol", "compare"]
    for opt in ("--params", "--mismatch", "--duration", "--no-sampled", "--no-settle", "--seed", "--cases", "--out"):
        assert opt in words, w["rerun"]
    assert f"`{w['rerun']}`" in (out / "report.md").read_text()
    assert main(words[1:] + ["--quiet"]) == 0  # as printed, through the CLI entry
    sub = out / f"only-{w['index']}"
    batch_row = next(r for r in csv_rows(out / "cases.csv") if int(r["index"]) == w["index"])
    (one,) = csv_rows(sub / "cases.csv")
    assert untimed(one) == untimed(batch_row)
    assert {n: (out / n).read_bytes() for n in before} == before  # --only never writes over the batch
    only_summary = json.loads((sub / "summary.json").read_text())
    assert only_summary["n_cases"] == 1 and f"only case {w['index']} of 3" in (sub / "report.md").read_text()


def test_other_parameters_are_refused_naming_the_fields(batch, run_main):
    out, _, argv = batch
    r = run_main(*compare_cmd("--cases", "3", "--seed", "2", "--mismatch", "0.1", "--duration", "0.05",
                              "--no-sampled", "--no-settle", "--out", str(out))[3:])  # in this process
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "different batch" in r.stderr and "params_sha256" in r.stderr and "parameter J_l" in r.stderr


def test_a_smaller_case_count_is_refused_so_the_report_matches_cases_csv(batch, run_main):
    out, pfile, _ = batch
    before = (out / "report.md").read_bytes()
    r = run_main(*compare_cmd("--cases", "2", "--seed", "2", "--mismatch", "0.1", "--duration", "0.05",
                              "--no-sampled", "--no-settle", "--params", str(pfile), "--out", str(out))[3:])
    assert r.returncode == 2 and "holds 3 cases" in r.stderr and "--cases 3" in r.stderr, r.stderr
    assert (out / "report.md").read_bytes() == before


def test_a_second_writer_is_refused_while_the_first_runs(tmp_path):
    out = tmp_path / "o"
    args = ("--cases", "4", "--seed", "7", "--workers", "1", "--no-plots", "--out", str(out))
    first = subprocess.Popen(compare_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lock = out / ".tscontrol-compare.lock"
    deadline = time.time() + 120
    while not lock.exists() and time.time() < deadline and first.poll() is None:
        time.sleep(0.02)
    assert lock.exists(), first.communicate()
    second = subprocess.run(compare_cmd(*args), capture_output=True, text=True, timeout=120)
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert second.returncode == 2, second.stderr
    assert len(second.stderr.strip().splitlines()) == 1
    assert f"in use by another tscontrol compare (pid {first.pid})" in second.stderr
    rows = csv_rows(out / "cases.csv")
    assert sorted(int(r["index"]) for r in rows) == [0, 1, 2, 3]  # each case once
    assert not lock.exists()


def test_the_lock_of_a_dead_process_is_taken_over(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "o"
    out.mkdir()
    lock = out / ".tscontrol-compare.lock"
    lock.write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "started": 0.0}))
    r = subprocess.run(compare_cmd("--cases", "1", "--seed", "7", "--workers", "1", "--no-plots", "--no-settle", "--out", str(out)),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(csv_rows(out / "cases.csv")) == 1 and not lock.exists()


def test_a_live_lock_is_respected_by_the_api(tmp_path):
    from tscontrol.compare import CompareConfig, run_batch
    from tscontrol.errors import BatchInUseError

    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / ".tscontrol-compare.lock").write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname()}))
        with pytest.raises(BatchInUseError, match=f"pid {holder.pid}"):
            run_batch(CompareConfig(n_cases=1), out_dir=tmp_path)
    finally:
        holder.kill()
        holder.wait()
    assert not (tmp_path / "cases.csv").exists()


def test_an_interrupted_run_says_so_and_lists_only_files_written(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(compare_cmd("--cases", "30", "--seed", "6", "--workers", "1", "--no-settle", "--out", str(out)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not ((out / "cases.csv").exists() and len(csv_rows(out / "cases.csv")) >= 2):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    k = len(csv_rows(out / "cases.csv"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["n_cases"] == k and summary["n_planned"] == 30
    assert f"interrupted: {k} of 30 cases" in (out / "report.md").read_text()
    assert f"interrupted: {k} of 30 cases" in stdout
    written = next(line for line in stdout.splitlines() if line.startswith("written:"))
    assert ".png" not in written and "Plots:" not in (out / "report.md").read_text()
    for name in written.split(f"{out}/", 1)[1].split(", "):
        assert (out / name.strip()).is_file(), name
