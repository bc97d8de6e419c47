"""The C compiler check and the one JIT path, shared by the simulators and the code generator.

Nothing here imports the rest of tscontrol beyond :mod:`tscontrol.errors`, so every layer
(``sim``, ``codegen``) can use it without an upward import.

* :func:`compiler`: the C compiler on the PATH (``$CC`` if set, else ``gcc``, else ``cc``).
* :func:`run`: run a command, raise :class:`~tscontrol.errors.TscontrolError` with its
  messages on a nonzero exit.
* :func:`jit_function`: a CasADi Function generated as C, compiled with :func:`compiler` and
  loaded with ``casadi.external`` (cached on disk by a hash of the source, in
  ``$TSCONTROL_CACHE/jit`` or ``~/.cache/tscontrol/jit``); ``TSCONTROL_JIT=0`` or no
  compiler returns the Function itself (CasADi's virtual machine).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from tscontrol.errors import TscontrolError


def compiler() -> str | None:
    """Path of the C compiler (``$CC`` if set and found, else ``gcc``, else ``cc``), or None."""
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def have_compiler() -> bool:
    """Whether :func:`compiler` finds a C compiler."""
    return compiler() is not None


def run(cmd, cwd=None) -> subprocess.CompletedProcess:
    """Run ``cmd``; raise :class:`~tscontrol.errors.TscontrolError` with its stderr if it fails."""
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise TscontrolError(f"command failed ({proc.returncode}): {' '.join(map(str, cmd))}\n{proc.stderr}")
    return proc


def _cache_dir() -> Path:
    d = Path(os.environ.get("TSCONTROL_CACHE", Path.home() / ".cache" / "tscontrol")) / "jit"
    d.mkdir(parents=True, exist_ok=True)
    return d


def jit_function(f: ca.Function, flags=("-O2",)) -> ca.Function:
    """``f`` generated as C (double), compiled with :func:`compiler` and loaded; ``f`` itself
    if ``TSCONTROL_JIT=0``, if there is no compiler or if the compilation fails.

    The shared object is cached by a hash of the C source, the flags and the CasADi version,
    so a second call (also in another process) only loads it.
    """
    if os.environ.get("TSCONTROL_JIT", "1") == "0":
        return f
    cc = compiler()
    if cc is None:
        return f
    name = f.name()
    cg = ca.CodeGenerator(name + ".c", {"with_header": False, "casadi_real": "double"})
    cg.add(f)
    src = cg.dump()
    tag = hashlib.sha1((src + " ".join(flags) + ca.__version__).encode()).hexdigest()[:16]
    so = _cache_dir() / f"{name}_{tag}.so"
    if not so.exists():
        # compile next to the target and rename atomically: parallel workers never load half a file
        with tempfile.TemporaryDirectory(dir=so.parent) as tmp:
            c_file = Path(tmp) / (name + ".c")
            c_file.write_text(src)
            out = Path(tmp) / "out.so"
            proc = subprocess.run(
                [cc, *flags, "-shared", "-fPIC", str(c_file), "-o", str(out), "-lm"],
                capture_output=True, text=True,
            )
            if proc.returncode != 0:
                return f
            os.replace(out, so)
    return ca.external(name, str(so))
