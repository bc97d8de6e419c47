"""Deterministic cost of the generated C: executed instructions per call, and ARM code size.

Instruction counts do not depend on the machine's load, so they are the figures to compare
builds by (timings are in ``benchmarks/bench_codegen.py`` beside them).  One harness
(``templates/icount.c``) calls a wrapper function once per recorded input and marks the end of
every call; two counters split the executed instructions at the marks:

* x86-64 (:func:`count_x86`): the harness built with the host compiler and
  ``-DTSC_CALLGRIND``, run under ``valgrind --tool=callgrind --collect-atstart=no
  --toggle-collect=<wrapper>``; every mark is a ``CALLGRIND_DUMP_STATS``, so dump ``k`` holds
  exactly the instructions executed inside the wrapper (with the CasADi function and libm)
  during call ``k``;
* ARMv7 Thumb-2 (:func:`count_arm`): the harness cross-compiled with :data:`ARM_FLAGS`
  (``-static``), run under ``qemu-arm -singlestep -d exec,nochain`` (one log line per executed
  instruction); the lines between two entries of ``tsc_icount_mark()`` that lie outside
  ``main`` and the mark are the call's instructions (wrapper, CasADi function, libm).

Both count the wrapper ``tsc_<name>()`` inclusively, from its first instruction to its return:
what a caller pays for one call, without the caller's own argument set-up.

:func:`arm_code_size` reports ``size`` (text, data, bss in bytes) of the library objects built
with the Thumb-2 flags.  :func:`tools` says which counters are usable; each names the Debian
package of a missing tool (:data:`APT_PACKAGES`).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from tscontrol._build import compiler, run as _run
from tscontrol.codegen._templates import render
from tscontrol.codegen.generate import CASADI_NAME, WRAPPER_NAME, GeneratedCode

#: CasADi's prefix of the generated file's internal symbols (``tscontrol_casadi_f1``, ...).
CASADI_PREFIX = CASADI_NAME.split("_")[0] + "_"
from tscontrol.errors import TscontrolError

#: Cross compiler and flags of the ARMv7 Thumb-2 counts (a Cortex-A7 with VFPv4, hard float).
ARM_CC = "arm-linux-gnueabihf-gcc"
ARM_FLAGS = ("-O2", "-mthumb", "-mcpu=cortex-a7", "-mfpu=vfpv4", "-mfloat-abi=hard", "-static")
#: The tool of each counter and the Debian package it comes in.
APT_PACKAGES = {
    "valgrind": "valgrind",
    ARM_CC: "gcc-arm-linux-gnueabihf",
    "qemu-arm": "qemu-user",
    "arm-linux-gnueabihf-size": "binutils-arm-linux-gnueabihf",
    "arm-linux-gnueabihf-nm": "binutils-arm-linux-gnueabihf",
}
_COUNTERS = {
    "x86": ("valgrind",),
    "arm": (ARM_CC, "qemu-arm", "arm-linux-gnueabihf-nm"),
    "arm_size": (ARM_CC, "arm-linux-gnueabihf-size"),
}


def tools() -> dict:
    """``{counter: None if usable, else "apt-get install <packages>"}`` for ``x86``, ``arm``, ``arm_size``.

    ``x86`` also needs a host C compiler and ``<valgrind/callgrind.h>`` (package ``valgrind``).
    """
    out = {}
    for counter, progs in _COUNTERS.items():
        missing = [p for p in progs if shutil.which(p) is None]
        if counter == "x86" and not missing and compiler() is None:
            missing.append("gcc")
        out[counter] = None if not missing else "apt-get install " + " ".join(
            sorted({APT_PACKAGES.get(p, p) for p in missing}))
    return out


def _require(counter: str) -> None:
    why = tools()[counter]
    if why is not None:
        raise TscontrolError(f"instruction counts ({counter}) need tools that are missing: {why}")


def icount_harness_source(gen: GeneratedCode, samples: Mapping[str, Sequence[Sequence]]) -> str:
    """C source of the counting harness: ``./icount NAME`` calls ``tsc_NAME`` once per sample.

    ``samples[name]`` is a list of input tuples (one array-like per port), as for
    :func:`tscontrol.codegen.bench_harness_source`.  Every input is called once as a warm-up
    (lazy binding, first-touch effects), then once more between marks.
    """
    from tscontrol.codegen.build import input_tables

    tables = input_tables(gen, samples)
    body = [render("icount_loop.c", W=gen.functions[n].wrapper, NAME=n, K=len(samples[n])) for n in samples]
    return render("icount.c", WRAPPER_NAME=WRAPPER_NAME, INPUTS="".join(tables), BODY="".join(body))


def _write_harness(gen, samples, build_dir) -> Path:
    src = Path(build_dir) / "icount.c"
    src.write_text(icount_harness_source(gen, samples))
    return src


def count_x86(gen: GeneratedCode, samples, build_dir=None, opt="-O2") -> dict:
    """Instructions per call on the host (x86-64) under callgrind: ``{name: int array}``, one per sample.

    The harness and library are built with the host compiler, the strict flags and ``opt``.
    """
    _require("x86")
    cc = compiler()
    build_dir = Path(build_dir or gen.out_dir)
    src = _write_harness(gen, samples, build_dir)
    exe = build_dir / "icount-x86"
    flags = [f for f in gen.cflags if f != "-O2"] + opt.split()
    _run([cc, *flags, "-DTSC_CALLGRIND", "-Wl,-z,now", "-I", str(gen.out_dir), "-o", str(exe), str(src),
          *map(str, gen.library_sources), "-lm"])
    out = {}
    for name in samples:
        w = gen.functions[name].wrapper
        with tempfile.TemporaryDirectory(dir=build_dir) as tmp:
            base = Path(tmp) / "cg.out"
            _run(["valgrind", "--tool=callgrind", "--collect-atstart=no", f"--toggle-collect={w}",
                  f"--callgrind-out-file={base}", "--dump-line=no", "--compress-strings=no", str(exe), name])
            dumps = sorted(Path(tmp).glob("cg.out.*"), key=lambda p: int(p.suffix[1:]))
            counts = [_callgrind_total(p) for p in dumps]
        k = len(samples[name])
        if len(counts) < k + 1:
            raise TscontrolError(f"callgrind: {len(counts)} dumps for {k} calls of {name}")
        out[name] = np.array(counts[1 : k + 1], dtype=np.int64)  # dump 1: the warm-up
    return out


def _callgrind_total(path: Path) -> int:
    for line in path.read_text().splitlines():
        if line.startswith(("summary:", "totals:")):
            return int(line.split()[1])
    return 0  # a dump with no event carries no summary line


def build_arm(gen: GeneratedCode, samples, build_dir=None) -> Path:
    """The counting harness cross-compiled for ARMv7 Thumb-2 (:data:`ARM_FLAGS`, static)."""
    _require("arm")
    build_dir = Path(build_dir or gen.out_dir)
    src = _write_harness(gen, samples, build_dir)
    exe = build_dir / "icount-arm"
    flags = [f for f in gen.cflags if f != "-O2"]
    _run([ARM_CC, *flags, *ARM_FLAGS, "-I", str(gen.out_dir), "-o", str(exe), str(src),
          *map(str, gen.library_sources), "-lm"])
    return exe


def _symbol_ranges(exe: Path, names) -> list[tuple[int, int]]:
    out = _run(["arm-linux-gnueabihf-nm", "-S", str(exe)]).stdout
    ranges = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] in names and parts[2] in "tT":
            a = int(parts[0], 16) & ~1
            ranges[parts[3]] = (a, a + int(parts[1], 16))
    if set(ranges) != set(names):
        raise TscontrolError(f"icount: symbols {sorted(set(names) - set(ranges))} not found in {exe.name}")
    return [ranges[n] for n in names]


def count_arm(gen: GeneratedCode, samples, build_dir=None) -> dict:
    """Instructions per call on ARMv7 Thumb-2 under ``qemu-arm``: ``{name: int array}``, one per sample."""
    build_dir = Path(build_dir or gen.out_dir)
    exe = build_arm(gen, samples, build_dir)
    (m0, m1), (main0, main1) = _symbol_ranges(exe, ("tsc_icount_mark", "main"))
    out = {}
    for name in samples:
        k = len(samples[name])
        with tempfile.TemporaryDirectory(dir=build_dir) as tmp:
            fifo = Path(tmp) / "exec.log"
            os.mkfifo(fifo)
            proc = subprocess.Popen(["qemu-arm", "-singlestep", "-d", "exec,nochain", "-D", str(fifo), str(exe), name],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            counts, cur = [], None
            with open(fifo, "rb") as log:
                for line in log:
                    if not line.startswith(b"Trace"):
                        continue
                    pc = int(line.split(b"/", 2)[1], 16)
                    if pc == m0:
                        if cur is not None:
                            counts.append(cur)
                        cur = 0
                    elif cur is not None and not (m0 <= pc < m1 or main0 <= pc < main1):
                        cur += 1
            err = proc.communicate()[1]
            if proc.returncode != 0:
                raise TscontrolError(f"qemu-arm {exe.name} {name} failed ({proc.returncode}): {err.decode()[-500:]}")
        if len(counts) != k:
            raise TscontrolError(f"qemu-arm: {len(counts)} marked calls for {k} samples of {name}")
        out[name] = np.array(counts, dtype=np.int64)
    return out


def arm_code_size(gen: GeneratedCode, build_dir=None) -> dict:
    """``{object: (text, data, bss)}`` [bytes] of the library objects built with :data:`ARM_FLAGS`
    (without ``-static``, which is a link flag), by ``arm-linux-gnueabihf-size``."""
    _require("arm_size")
    build_dir = Path(build_dir or gen.out_dir)
    out = {}
    for src in gen.library_sources:
        obj = build_dir / (src.stem + ".thumb2.o")
        _run([ARM_CC, *[f for f in gen.cflags if f != "-O2"], *[f for f in ARM_FLAGS if f != "-static"],
              "-I", str(gen.out_dir), "-c", str(src), "-o", str(obj)])
        line = _run(["arm-linux-gnueabihf-size", str(obj)]).stdout.splitlines()[1].split()
        out[src.stem] = (int(line[0]), int(line[1]), int(line[2]))
    return out


def summary(counts) -> dict:
    """``{"worst", "median", "best", "n"}`` of an array of instruction counts."""
    c = np.asarray(counts)
    return {"worst": int(c.max()), "median": float(np.median(c)), "best": int(c.min()), "n": int(c.size)}


def casadi_function_names(gen: GeneratedCode) -> dict:
    """``{C symbol: CasADi Function name}`` of the static functions in ``tscontrol_casadi.c``
    (CasADi writes ``/* name:(inputs)->(outputs) */`` above each ``casadi_fN``)."""
    import re

    text = (Path(gen.out_dir) / "tscontrol_casadi.c").read_text()
    return {m.group(2): m.group(1) for m in re.finditer(r"/\* (\w+):\(.*?\*/\nstatic int (casadi_f\d+)\(", text)}


def profile_x86(gen: GeneratedCode, samples, name: str, build_dir=None, opt="-O2") -> dict:
    """Instructions per call of ``tsc_<name>`` split by callee, on x86-64 under callgrind.

    Returns ``{callee: mean instructions per call}`` over the inputs ``samples[name]``,
    inclusive (a stage's libm calls count in the stage): every CasADi Function the call
    evaluates, named as in Python (e.g. ``ctl_estimate``, ``sqtoc``), the libm entry points
    (``atan2``, ``__sincos_fma``, ...) and ``"total"``.  A stage a call does not evaluate (a
    branch not taken) counts 0 in it.  The build adds ``-fno-inline`` to ``opt`` so that each
    CasADi function stays a function of its own: the total is then a little above the
    :func:`count_x86` figure of the same inputs.
    """
    import re

    _require("x86")
    cc = compiler()
    build_dir = Path(build_dir or gen.out_dir)
    src = _write_harness(gen, {name: samples[name]}, build_dir)
    exe = build_dir / "icount-profile"
    flags = [f for f in gen.cflags if f != "-O2"] + opt.split() + ["-fno-inline"]
    _run([cc, *flags, "-g", "-Wl,-z,now", "-I", str(gen.out_dir), "-o", str(exe), str(src),
          *map(str, gen.library_sources), "-lm"])
    names = casadi_function_names(gen)
    calls = 2 * len(samples[name])  # the warm-up pass and the counted pass
    with tempfile.TemporaryDirectory(dir=build_dir) as tmp:
        out = Path(tmp) / "cg.out"
        _run(["valgrind", "--tool=callgrind", "--collect-atstart=no", f"--toggle-collect={gen.functions[name].wrapper}",
              f"--callgrind-out-file={out}", "--compress-strings=no", str(exe), name])
        text = _run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", "--show-percs=no",
                     "--auto=no", str(out)]).stdout
    res = {}
    for line in text.splitlines():
        m = re.match(r"\s*([\d,]+)\s+(.*)$", line)
        if not m:
            continue
        n = int(m.group(1).replace(",", "")) / calls
        what = m.group(2)
        if what.startswith("PROGRAM TOTALS"):
            res["total"] = n
            continue
        if not what.endswith("]") or ":" not in what:
            continue  # an inlined file's share of a function listed in full elsewhere
        fn = what.rsplit(" [", 1)[0].split(":", 1)[1]
        fn = re.sub(r"\.(constprop|isra|part|cold)\.\d+", "", fn)
        fn = fn[len(CASADI_PREFIX):] if fn.startswith(CASADI_PREFIX) else fn
        key = names.get(fn, fn)
        res[key] = max(res.get(key, 0.0), n)
    return res
