"""Batch runs: cases -> workers (process pool or Dask) -> ``cases.csv`` -> summary and report.

Nothing is lost:

* every finished case is appended to ``cases.csv`` as one complete line and flushed at
  once, so an interrupt (Ctrl-C) or a killed run leaves a valid file;
* re-running with the same ``--out`` reads ``cases.csv`` and only runs the missing cases
  (``run.json`` in the folder pins seed, plant, mismatch and the parameters' SHA-256, so a
  different batch is refused, naming the fields that differ, rather than mixed in; a
  smaller ``n_cases`` than the folder holds is refused, so the report always describes
  exactly the rows of ``cases.csv``);
* one writer per folder: a lock file (:class:`BatchLock`) refuses a second run on the same
  folder; the lock of a process that is no longer alive is taken over;
* ``only=`` runs go to their own sub-folder ``only-I-J/`` (own ``cases.csv``, report and
  summary), so re-running a case never touches the batch's files;
* the drive parameters are copied to ``params.toml`` in the folder, and every re-run
  command of the report names it (with every other option that defines the case);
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
import dataclasses
import glob
import hashlib
import json
import math
import os
import shlex
import socket
import sys
import time
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from tscontrol import __version__
from tscontrol.cases import generate_cases
from tscontrol.control.sqtoc import sqtoc_preset
from tscontrol.compare.evaluate import COLUMNS, INT_COLUMNS, PLANTS, TEXT_COLUMNS, evaluate_case
from tscontrol.errors import BatchInUseError, InputError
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
    settle : bool
        Compute the settle optimum (STPM target ``"settle"``, on drive plants also the
        full drive's) and make the headline gap the settle gap; off: the headline is the
        gap to the band optimum (the earlier definition).
    sqtoc : str
        The controller's SQTOC, a preset of :func:`tscontrol.control.sqtoc.sqtoc_preset`
        (``"settle"``, the default; ``"equilibrium"``, the previous default; ``"paper"``); on
        drive plants the settle-aware SQTOC gets the Kalman filter's margin
        (:func:`tscontrol.control.controller.deployed_sqtoc_config`).  Part of the batch key.
    stpm_starts : int
        Initial guesses the STPM solves at least (it solves more when they disagree); 2 guards
        against a poor local optimum.  The band and point optima stop after a first start that
        converges and verifies (:class:`~tscontrol.optimal.AbstractSTPM`, ``early_stop``); the
        settle optimum's own band and point starts always solve this many.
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
    settle: bool = True
    sqtoc: str = "settle"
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
        sqtoc_preset(self.sqtoc)  # InputError naming the presets
        if self.stpm_starts not in (1, 2, 3, 4, 5, 6):
            raise InputError(f"STPM starts must be 1..6, got {self.stpm_starts!r}")
        if self.only is not None:
            bad = [i for i in self.only if not 0 <= i < self.n_cases]
            if bad:
                raise InputError(f"case index {bad[0]} is outside 0..{self.n_cases - 1}")

    def batch_key(self, pars: DrivePars | None = None) -> dict:
        """What identifies the batch in an output folder (resume refuses a different one).

        With ``pars`` it includes ``params_sha256`` (:func:`params_hash`); ``only`` runs
        add their indices (they have their own folder, :func:`batch_folder`).
        """
        key = {"seed": self.seed, "plant": self.plant, "mismatch": self.mismatch, "duration": self.duration,
               "stpm_starts": self.stpm_starts}
        if self.commission:
            key["commission"] = True
        if not self.sampled:
            key["sampled"] = False
        if not self.settle:
            key["settle"] = False
        key["sqtoc"] = self.sqtoc  # always: a folder of the previous default has none and is refused
        if pars is not None:
            key["params_sha256"] = params_hash(pars)
        if self.only is not None:
            key["only"] = sorted(set(self.only))
        return key

    def case_options(self) -> list[str]:
        """The CLI options besides ``--seed``, ``--only``, ``--params`` and ``--out`` that define its cases' rows."""
        default = {f.name: f.default for f in dataclasses.fields(self)}
        opts = ["--cases", str(self.n_cases), "--plant", self.plant]
        if self.mismatch:
            opts += ["--mismatch", repr(float(self.mismatch))]
        if self.duration != default["duration"]:
            opts += ["--duration", repr(float(self.duration))]
        if self.stpm_starts != default["stpm_starts"]:
            opts += ["--stpm-starts", str(self.stpm_starts)]
        if not self.sampled:
            opts.append("--no-sampled")
        if not self.settle:
            opts.append("--no-settle")
        if self.sqtoc != default["sqtoc"]:
            opts += ["--sqtoc", self.sqtoc]
        if self.commission:
            opts.append("--commission")
        return opts


def params_hash(pars: DrivePars) -> str:
    """SHA-256 of the drive parameters (canonical JSON of :meth:`DrivePars.to_dict`)."""
    return hashlib.sha256(json.dumps(pars.to_dict(), sort_keys=True).encode()).hexdigest()


def batch_folder(config: CompareConfig, out_dir) -> Path:
    """Where a batch writes: ``out_dir`` itself, or ``out_dir/only-I-J`` for an ``only`` run."""
    out_dir = Path(out_dir)
    if config.only is None:
        return out_dir
    idx = sorted(set(config.only))
    name = "only-" + "-".join(str(i) for i in idx)
    if len(name) > 80:
        name = f"only-{len(idx)}-cases-" + hashlib.sha256(name.encode()).hexdigest()[:12]
    return out_dir / name


def rerun_command(index: int, config: CompareConfig, params_file=None, out_dir=None) -> str:
    """The ``tscontrol compare`` command that re-runs case ``index`` of this batch alone.

    It keeps every option that defines the case (:meth:`CompareConfig.case_options`),
    the parameter file and ``--out``; with ``--only`` the run writes into its own
    sub-folder of ``--out`` (:func:`batch_folder`), never over the batch.
    """
    words = ["tscontrol", "compare", "--seed", str(config.seed), "--only", str(index), *config.case_options()]
    if params_file is not None:
        words += ["--params", str(params_file)]
    if out_dir is not None:
        words += ["--out", str(out_dir)]
    return " ".join(shlex.quote(w) for w in words)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


class BatchLock:
    """One writer per output folder: a lock file ``.tscontrol-compare.lock`` holding pid and host.

    Re-entrant within one process (the CLI holds it over the run and the report).  A lock
    whose process is no longer alive (same host, pid gone) is taken over; a lock from
    another host is respected.

    Raises
    ------
    BatchInUseError
        On entry, when another live process holds the folder.
    """

    NAME = ".tscontrol-compare.lock"
    _held: dict = {}

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / self.NAME

    def _owner(self):
        try:
            info = json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            return None
        return info if isinstance(info, dict) else None

    def _create(self) -> bool:
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as fh:
            json.dump({"pid": os.getpid(), "host": socket.gethostname(), "started": time.time()}, fh)
        return True

    def __enter__(self):
        key = str(self.path.resolve())
        if key in self._held:
            self._held[key] += 1
            return self
        self.folder.mkdir(parents=True, exist_ok=True)
        for _ in range(5):
            if self._create():
                self._held[key] = 1
                return self
            owner = self._owner()
            if owner is None:  # being written this instant, or unreadable: look again
                time.sleep(0.05)
                owner = self._owner()
            pid = owner.get("pid") if owner else None
            host = owner.get("host") if owner else None
            if isinstance(pid, int) and (host != socket.gethostname() or _pid_alive(pid)):
                where = "" if host == socket.gethostname() else f" on host {host}"
                raise BatchInUseError(
                    f"output folder {str(self.folder)!r} is in use by another tscontrol compare (pid {pid}{where}); "
                    f"wait for it to finish or choose another --out (a stale lock is {self.NAME})",
                    folder=str(self.folder), pid=pid)
            self._take_over(pid)
        raise BatchInUseError(f"output folder {str(self.folder)!r}: could not take its lock {self.NAME}",
                              folder=str(self.folder))

    def _take_over(self, dead_pid):
        """Remove a dead process's lock; a short-lived guard file keeps two takers from racing."""
        guard = self.folder / (self.NAME + ".takeover")
        try:
            fd = os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                if time.time() - guard.stat().st_mtime > 10.0:  # left by a taker that died
                    guard.unlink()
            except FileNotFoundError:
                pass
            time.sleep(0.05)
            return
        try:
            os.close(fd)
            owner = self._owner()
            if owner is None or owner.get("pid") == dead_pid:
                try:
                    self.path.unlink()
                except FileNotFoundError:
                    pass
        finally:
            guard.unlink()

    def __exit__(self, *exc):
        key = str(self.path.resolve())
        self._held[key] -= 1
        if self._held[key] == 0:
            del self._held[key]
            owner = self._owner()
            if owner and owner.get("pid") == os.getpid():
                self.path.unlink()
        return False


def _differences(old: dict, new: dict) -> list[str]:
    """``name old there -> new here`` for every field of run.json's identity that differs."""
    out = []
    ob, nb = old.get("batch", {}), new["batch"]
    for k in sorted(set(ob) | set(nb)):
        if k == "params_sha256" and k not in ob:
            continue  # a folder of an earlier version: the parameters are compared field by field below
        if ob.get(k) != nb.get(k):
            out.append(f"{k} {ob.get(k, '(unset)')} there, {nb.get(k, '(unset)')} here")
    op, np_ = old.get("params", {}), new["params"]
    for k in sorted(set(op) | set(np_)):
        if op.get(k) != np_.get(k):
            out.append(f"parameter {k} {op.get(k, '(unset)')!r} there, {np_.get(k, '(unset)')!r} here")
    return out


@dataclass
class BatchResult:
    """Rows of a batch (``cases.csv``) and its summary."""

    config: CompareConfig
    rows: list
    summary: dict
    out_dir: Path | None
    interrupted: bool = False
    n_planned: int = 0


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
        Output folder (``cases.csv``, ``run.json``, ``params.toml``; the report is written by
        :func:`tscontrol.compare.report.write_report`); an ``only`` run writes into
        ``out_dir/only-I-J`` (:func:`batch_folder`).  ``None`` keeps everything in memory.
    quiet : bool
        No progress bar.

    Raises
    ------
    InputError
        The folder holds a different batch (the message names the differing fields) or
        more cases than ``config.n_cases``.
    BatchInUseError
        Another live process is writing into the folder (:class:`BatchLock`).
    """
    config.validate()
    pars = pars or DrivePars()
    if out_dir is None:
        return _run_batch(config, pars, None, None, quiet, progress)
    root = Path(out_dir)
    folder = batch_folder(config, root)
    folder.mkdir(parents=True, exist_ok=True)
    with BatchLock(folder):
        return _run_batch(config, pars, folder, root, quiet, progress)


def _run_batch(config, pars, folder, root, quiet, progress):
    from tscontrol.compare.report import summarise

    cases = generate_cases(pars, config.n_cases, config.seed, config.mismatch)
    if config.only is not None:
        cases = [cases[i] for i in sorted(set(config.only))]
    meta = {"batch": config.batch_key(pars), "params": pars.to_dict()}
    done_rows = []
    writer = None
    params_file = None if pars == DrivePars() else "PARAMS.toml"
    out_dir = folder
    if folder is not None:
        run_json = folder / "run.json"
        if run_json.exists():
            old = json.loads(run_json.read_text())
            diff = _differences(old, meta)
            if diff:
                raise InputError(
                    f"output folder {str(folder)!r} holds a different batch ({'; '.join(diff)}); "
                    "choose another --out or delete it"
                )
        else:
            run_json.write_text(json.dumps({**meta, "n_cases": config.n_cases, "versions": versions()}, indent=2))
        if params_file is not None:
            params_file = folder / "params.toml"
            if not params_file.exists():
                pars.to_toml(params_file)
        done_rows = read_rows(folder / "cases.csv")
        if config.only is None:
            beyond = sorted({r["index"] for r in done_rows if r["index"] >= config.n_cases})
            if beyond:
                n_there = len({r["index"] for r in done_rows})
                raise InputError(
                    f"output folder {str(folder)!r} holds {n_there} cases (indices up to {beyond[-1]}), more than "
                    f"--cases {config.n_cases}: its report must describe every row of cases.csv, so use "
                    f"--cases {beyond[-1] + 1} (or more), --only to re-run single cases, or another --out"
                )
        writer = _CsvAppender(folder / "cases.csv")
    done = {r["index"] for r in done_rows}
    todo = [c for c in cases if c.index not in done]

    options = {"plant": config.plant, "duration": config.duration, "sampled": config.sampled, "settle": config.settle,
               "sqtoc": config.sqtoc, "stpm_starts": config.stpm_starts, "faults": config.faults, "commission": config.commission}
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
    first = {}
    for r in done_rows + new_rows:  # one row per case, the first written
        if r["index"] in wanted:
            first.setdefault(r["index"], r)
    rows = [first[i] for i in sorted(first)]
    summary = summarise(rows, config, pars, versions(), params_file=params_file, rerun_out=root,
                        n_planned=len(cases), interrupted=interrupted)
    return BatchResult(config=config, rows=rows, summary=summary, out_dir=out_dir, interrupted=interrupted,
                       n_planned=len(cases))
