"""Batch runs: cases -> workers (process pool or Dask) -> ``cases.csv`` -> summary and report.

Nothing is lost:

* every finished case is appended to ``cases.csv`` as one complete line and flushed at
  once, so an interrupt (Ctrl-C) or a killed run leaves a valid file;
* re-running with the same ``--out`` reads ``cases.csv`` and only runs the missing cases
  (``run.json`` in the folder pins seed, plant, mismatch and parameters, so a different
  batch is refused rather than mixed in);
* a case that raises is recorded with ``status=failed`` and its error; one that exceeds
  the case timeout with ``status=timeout`` (its worker is killed and replaced); one whose
  worker dies with ``status=worker-died``; the batch goes on.

Local runs use :class:`pebble.ProcessPool` (processes, not threads: Ipopt with MUMPS is not
thread-safe; timed-out workers are killed).  ``scheduler=ADDRESS`` sends the cases to an
existing Dask distributed cluster instead; there the timeout is enforced by the collector
(the case is recorded as timed out and cancelled) and a worker that dies is Dask's to
retry (``KilledWorker`` after its allowed failures is recorded as ``worker-died``).
"""

from __future__ import annotations

import csv
import glob
import json
import math
import os
import sys
import time
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from tscontrol import __version__
from tscontrol.cases import generate_cases
from tscontrol.compare.evaluate import COLUMNS, INT_COLUMNS, PLANTS, TEXT_COLUMNS, evaluate_case
from tscontrol.errors import InputError
from tscontrol.params import DrivePars


@dataclass(frozen=True)
class CompareConfig:
    """Settings of one batch (plain data; recorded in ``run.json`` and ``summary.json``).

    Parameters
    ----------
    n_cases : int
        Number of cases drawn from ``seed`` by :func:`tscontrol.cases.generate_cases`.
    seed : int
    plant : {"abstract", "drive-avg", "drive-pwm"}
        Where the SQTOC runs.
    mismatch : float
        Plant-parameter mismatch fraction on J_m, J_l, c, L_q, psi_m (0: none).
    workers : int or None
        Local worker processes (default: the number of cores).
    scheduler : str or None
        Address of an existing Dask scheduler; ``None`` runs locally.
    case_timeout : float
        Seconds one case may take before it is recorded as ``timeout``.
    duration : float
        Simulated time per case [s].
    only : tuple of int or None
        Run only these case indices (re-run a single case of a batch).
    sampled : bool
        Also compute the sampled-time limit N* h per case.
    stpm_starts : int
        Initial guesses the STPM solves at least (it solves more when they disagree); 2 guards
        against a poor local optimum, 1 halves the STPM time.
    faults : dict
        Fault injection for tests of the harness: ``{"raise": [i], "kill": [i], "sleep": [i]}``.
    commission : bool
        Drive plants: identify each case's plant first
        (:func:`tscontrol.sim.commissioning.commission`, from the controller's parameters)
        and run the default controller on the identified parameters, as a drive is deployed
        after commissioning.  The columns ``ident_error_max`` and ``commission_time_s``
        record the largest relative identification error and its cost.
    """

    n_cases: int = 50
    seed: int = 0
    plant: str = "abstract"
    mismatch: float = 0.0
    workers: int | None = None
    scheduler: str | None = None
    case_timeout: float = 300.0
    duration: float = 0.08
    only: tuple | None = None
    sampled: bool = True
    stpm_starts: int = 2
    faults: dict = field(default_factory=dict)
    commission: bool = False

    def validate(self) -> None:
        if self.plant not in PLANTS:
            raise InputError(f"plant must be one of {', '.join(PLANTS)}, got {self.plant!r}")
        if not (isinstance(self.n_cases, int) and self.n_cases >= 1):
            raise InputError(f"number of cases must be a positive integer, got {self.n_cases!r}")
        if not (math.isfinite(self.mismatch) and 0.0 <= self.mismatch < 1.0):
            raise InputError(f"mismatch must be a fraction in [0, 1), got {self.mismatch!r}")
        if self.workers is not None and self.workers < 1:
            raise InputError(f"workers must be >= 1, got {self.workers!r}")
        if not (math.isfinite(self.case_timeout) and self.case_timeout > 0):
            raise InputError(f"case timeout must be > 0 s, got {self.case_timeout!r}")
        if not (math.isfinite(self.duration) and 0 < self.duration <= 10):
            raise InputError(f"duration must be in (0, 10] s, got {self.duration!r}")
        if self.commission and self.plant == "abstract":
            raise InputError("commissioning needs a drive plant (--plant drive-avg or drive-pwm)")
        if self.stpm_starts not in (1, 2, 3, 4, 5, 6):
            raise InputError(f"STPM starts must be 1..6, got {self.stpm_starts!r}")
        if self.only is not None:
            bad = [i for i in self.only if not 0 <= i < self.n_cases]
            if bad:
                raise InputError(f"case index {bad[0]} is outside 0..{self.n_cases - 1}")

    def batch_key(self) -> dict:
        """What identifies the batch in an output folder (resume refuses a different one)."""
        key = {"seed": self.seed, "plant": self.plant, "mismatch": self.mismatch, "duration": self.duration,
               "stpm_starts": self.stpm_starts}
        if self.commission:
            key["commission"] = True
        return key


@dataclass
class BatchResult:
    """Rows of a batch (``cases.csv``) and its summary."""

    config: CompareConfig
    rows: list
    summary: dict
    out_dir: Path | None
    interrupted: bool = False


def versions() -> dict:
    """Versions of tscontrol, CasADi and Ipopt (from CasADi's bundled libipopt)."""
    ipopt = "unknown"
    libs = sorted(glob.glob(os.path.join(os.path.dirname(ca.__file__), "libipopt*.*.*.*")))
    for lib in libs:
        tail = os.path.basename(lib).split(".so.")[-1].split(".dylib")[0]
        if tail.count(".") == 2:
            ipopt = tail
            break
    return {"tscontrol": __version__, "casadi": ca.CasadiMeta.version(), "ipopt": ipopt, "python": sys.version.split()[0]}


# ----------------------------------------------------------------------------- CSV I/O
def read_rows(path: Path) -> list[dict]:
    """Read ``cases.csv``, dropping a truncated last line (a run killed mid-write)."""
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        lines = fh.read().splitlines(keepends=True)
    if not lines:
        return []
    header = next(csv.reader([lines[0]]))
    rows, good = [], [lines[0]]
    for line in lines[1:]:
        vals = next(csv.reader([line]), [])
        if len(vals) != len(header) or not line.endswith("\n"):
            continue  # truncated line: the case will be re-run
        rows.append(_parse_row(dict(zip(header, vals))))
        good.append(line)
    if len(good) != len(lines):
        with open(path, "w", newline="") as fh:
            fh.writelines(good)
    return rows


def _parse_row(raw: dict) -> dict:
    row = {}
    for k, v in raw.items():
        if k in TEXT_COLUMNS or v == "":
            row[k] = v
        elif k in INT_COLUMNS:
            row[k] = int(v)
        else:
            try:
                row[k] = float(v)
            except ValueError:
                row[k] = v
    return row


class _CsvAppender:
    def __init__(self, path: Path):
        new = not path.exists() or path.stat().st_size == 0
        self.fh = open(path, "a", newline="")
        self.w = csv.DictWriter(self.fh, fieldnames=COLUMNS, extrasaction="ignore")
        if new:
            self.w.writeheader()
            self._flush()

    def _flush(self):
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def write(self, row: dict):
        self.w.writerow({k: _fmt(row.get(k, "")) for k in COLUMNS})
        self._flush()

    def close(self):
        self.fh.close()


def _fmt(v):
    if isinstance(v, float):
        return repr(v)
    return v


# ----------------------------------------------------------------------------- executors
def _failed_row(case, plant, status, error):
    row = {k: "" for k in COLUMNS}
    row.update(seed=case.seed, index=case.index, plant=plant, status=status, error=error,
               x3_from=case.x_init[3], x3_ref=case.x3_ref, step=case.step, d=case.d,
               omega_l0=case.omega_l0, oscillating=int(case.oscillating),
               plant_factors=json.dumps(case.plant_factors, sort_keys=True))
    return row


def _run_local(cases, pars_data, options, config, on_row):
    import pebble
    from pebble import ProcessExpired

    workers = config.workers or os.cpu_count() or 1
    with pebble.ProcessPool(max_workers=min(workers, len(cases))) as pool:
        futures = {}
        for c in cases:
            fut = pool.schedule(evaluate_case, args=(c.to_dict(), pars_data, options), timeout=config.case_timeout)
            futures[fut] = c
        try:
            for fut in as_completed(futures):
                c = futures[fut]
                try:
                    row = fut.result()
                except FutureTimeout:
                    row = _failed_row(c, config.plant, "timeout", f"exceeded the case timeout of {config.case_timeout:g} s")
                except ProcessExpired as exc:
                    row = _failed_row(c, config.plant, "worker-died", f"worker process died (exit code {exc.exitcode})")
                except Exception as exc:  # pragma: no cover - evaluate_case catches its own
                    row = _failed_row(c, config.plant, "failed", f"{type(exc).__name__}: {exc}")
                on_row(row)
        except BaseException:
            pool.stop()
            raise


def _run_dask(cases, pars_data, options, config, on_row):
    try:
        from distributed import Client
        from distributed import as_completed as dask_as_completed
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'tscontrol[dask]'") from None
    try:
        client = Client(config.scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {config.scheduler!r}: {exc}") from None
    try:
        futs = [client.submit(evaluate_case, c.to_dict(), pars_data, options, pure=False, key=f"tscontrol-case-{c.seed}-{c.index}-{time.time_ns()}") for c in cases]
        by_key = {f.key: c for f, c in zip(futs, cases)}
        started = time.monotonic()
        # The collector's timeout: with K workers, case i cannot start before about i/K
        # case timeouts; a case still unfinished past its deadline is recorded and cancelled.
        n_workers = max(len(client.scheduler_info().get("workers", {})), 1)
        deadline = {f.key: started + config.case_timeout * (1 + i // n_workers) for i, f in enumerate(futs)}
        pending = set(futs)
        ac = dask_as_completed(futs)
        while pending:
            done_any = False
            for fut in ac.next_batch(block=False) if ac.has_ready() else []:
                done_any = True
                pending.discard(fut)
                c = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as exc:
                    status = "worker-died" if type(exc).__name__ == "KilledWorker" else "failed"
                    row = _failed_row(c, config.plant, status, f"{type(exc).__name__}: {exc}")
                on_row(row)
            now = time.monotonic()
            for fut in list(pending):
                if now > deadline[fut.key]:
                    pending.discard(fut)
                    fut.cancel()
                    on_row(_failed_row(by_key[fut.key], config.plant, "timeout", f"exceeded the case timeout of {config.case_timeout:g} s"))
            if not done_any:
                time.sleep(0.02)
    finally:
        client.close()


# ----------------------------------------------------------------------------- batch
def run_batch(config: CompareConfig, pars: DrivePars | None = None, out_dir=None, quiet=True, progress=None) -> BatchResult:
    """Run (or resume) a batch; returns its rows and summary.

    Parameters
    ----------
    config : CompareConfig
    pars : DrivePars, optional
        Controller parameters (default: Table 1).  The plant uses the same ones unless
        ``config.mismatch`` draws per-case plant factors.
    out_dir : path, optional
        Output folder (``cases.csv``, ``run.json``; the report is written by
        :func:`tscontrol.compare.report.write_report`).  ``None`` keeps everything in memory.
    quiet : bool
        No progress bar.
    """
    from tscontrol.compare.report import summarise

    config.validate()
    pars = pars or DrivePars()
    cases = generate_cases(pars, config.n_cases, config.seed, config.mismatch)
    if config.only is not None:
        cases = [cases[i] for i in sorted(set(config.only))]
    meta = {"batch": config.batch_key(), "params": pars.to_dict()}
    done_rows = []
    writer = None
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        run_json = out_dir / "run.json"
        if run_json.exists():
            old = json.loads(run_json.read_text())
            if old.get("batch") != meta["batch"] or old.get("params") != meta["params"]:
                raise InputError(
                    f"output folder {str(out_dir)!r} holds a different batch ({old.get('batch')}); "
                    "choose another --out or delete it"
                )
        else:
            run_json.write_text(json.dumps({**meta, "versions": versions()}, indent=2))
        done_rows = read_rows(out_dir / "cases.csv")
        writer = _CsvAppender(out_dir / "cases.csv")
    done = {r["index"] for r in done_rows}
    todo = [c for c in cases if c.index not in done]

    options = {"plant": config.plant, "duration": config.duration, "sampled": config.sampled,
               "stpm_starts": config.stpm_starts, "faults": config.faults, "commission": config.commission}
    new_rows = []
    bar = None
    if not quiet and todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=f"compare ({config.plant})", unit="case", disable=None)

    def on_row(row):
        new_rows.append(row)
        if writer is not None:
            writer.write(row)
        if bar is not None:
            bar.update(1)
        if progress is not None:
            progress(row)

    interrupted = False
    try:
        if todo:
            if config.scheduler:
                _run_dask(todo, pars.to_dict(), options, config, on_row)
            else:
                _run_local(todo, pars.to_dict(), options, config, on_row)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    wanted = {c.index for c in cases}
    rows = sorted([r for r in done_rows + new_rows if r["index"] in wanted], key=lambda r: r["index"])
    summary = summarise(rows, config, pars, versions())
    return BatchResult(config=config, rows=rows, summary=summary, out_dir=out_dir, interrupted=interrupted)
