"""The planner's one I/O: shared libraries built with the system C compiler, cached on disk.

Both the CasADi functions of a :class:`planner.minmax.MinMaxProblem` and the solver's C kernels
(:mod:`planner.minmax.kernels`) are compiled once and kept in :func:`compiled_cache_dir` under a hash
of their source and flags, so a later process (or a second daemon) loads them instead of compiling.
Everything here returns None instead of raising when there is no compiler or a build fails: the
callers then fall back to the SX functions and numpy kernels, which give the same results.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

__all__ = ["COMPILE_LOCK", "compile_casadi_functions", "compiled_cache_dir", "shared_library"]

#: held while a library is built or loaded (one build of a source at a time in a process)
COMPILE_LOCK = threading.Lock()
_DEFAULT_CFLAGS = "-Og"


def compiled_cache_dir() -> Path:
    """Where compiled solver functions are cached: $PLANNER_CACHE_DIR or ~/.cache/coop_uav_tracking."""
    env = os.environ.get("PLANNER_CACHE_DIR")
    if env:
        return Path(env)
    return Path.home() / ".cache" / "coop_uav_tracking"


def shared_library(
    source: bytes, name: str, flags: Sequence[str], timeout_s: float, salt: bytes = b""
) -> Path | None:
    """The shared library built from the C ``source`` with ``flags``, cached in
    :func:`compiled_cache_dir` as ``<name>_<hash of source, salt and flags>.so``; on a miss it is
    compiled in a temporary folder and published atomically (concurrent builders never load a
    half-written library). None if there is no C compiler or the build fails. Call with
    :data:`COMPILE_LOCK` held."""
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None:
        return None
    digest = hashlib.sha256(source + salt + " ".join(flags).encode()).hexdigest()[:20]
    cache = compiled_cache_dir()
    lib = cache / f"{name}_{digest}.so"
    if lib.exists():
        return lib
    try:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / f"{name}.c"
            src.write_bytes(source)
            tmp_lib = Path(tmp) / "out.so"
            subprocess.run(
                [compiler, *flags, "-fPIC", "-shared", "-o", str(tmp_lib), str(src), "-lm"],
                check=True, capture_output=True, timeout=timeout_s,
            )
            fd, staged = tempfile.mkstemp(dir=cache, suffix=".so.tmp")
            os.close(fd)
            shutil.copyfile(tmp_lib, staged)
            os.replace(staged, lib)
    except (OSError, subprocess.SubprocessError):
        return None
    return lib


def compile_casadi_functions(functions: list[ca.Function], name: str) -> list[ca.Function] | None:
    """Generate C for ``functions``, compile to a shared library (cached by source hash), load them.

    Compiler flags come from $PLANNER_CFLAGS (default "-Og": the generated functions are one long
    straight-line block, which -Og evaluates several times faster than -O0 and compiles much sooner
    than -O1; docs/SOLVER.md has the measurements). IEEE semantics are the same at every level (no
    -ffast-math), so the results do not depend on the flag.

    Returns None if no C compiler is available or compilation fails (the caller keeps SX functions).
    """
    with COMPILE_LOCK, tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in functions:
            cg.add(fn)
        cg.generate(tmp + os.sep)
        source = (Path(tmp) / f"{name}.c").read_bytes()
        flags = os.environ.get("PLANNER_CFLAGS", _DEFAULT_CFLAGS).split()
        salt = str(getattr(ca, "__version__", "")).encode()
        lib = shared_library(source, name, flags, timeout_s=600.0, salt=salt)
        if lib is None:
            return None
        try:
            return [ca.external(fn.name(), str(lib)) for fn in functions]
        except RuntimeError:
            return None
