"""Compiled NLP callbacks: generated C, compiled once per structure and kept on disk.

A horizon NLP's callbacks (objective, constraints, their derivatives, the Hessian of the
Lagrangian) are evaluated by CasADi's virtual machine by default. With ``jit=True`` the
planner asks :func:`compiled_nlp` for a shared library instead: CasADi generates the C
source of the callbacks in the signatures the solver plugin uses, gcc compiles it (one to
two minutes for 2 teams of 3, H = 20), and the library is cached under
:func:`jit_cache_dir`, keyed on the serialized expressions, the plugin, the flags and
CasADi's version, so each structure compiles once per machine. Where no compiler works the
caller silently keeps the virtual machine (and says so in the plan and the result metadata).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)


def jit_cache_dir() -> Path:
    """Where compiled NLP callbacks are kept (``UAVPLAN_JIT_CACHE``, default ``~/.cache/uavplan/jit``)."""
    return Path(os.environ.get("UAVPLAN_JIT_CACHE", Path.home() / ".cache" / "uavplan" / "jit"))


def compiler_available() -> str | None:
    """The C compiler used for JIT (``CC`` or ``gcc`` / ``cc`` on the PATH), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


# -O1 with -fno-math-errno: the generated code never reads errno, so gcc may inline sqrt
# instead of calling libm for the errno check; the results are bit-identical. Measured on
# fig1a's structure (2 teams x 3, H = 20): nlp_hess_l 160 -> 128 us per evaluation, the other
# callbacks unchanged, compilation as long as -O1 alone (about 80 s). -O2 and -O3 gave no
# faster callbacks (within 3 %) for 1.6x and 1.7x the compilation time.
JIT_FLAGS = ("-O1", "-fno-math-errno", "-fPIC", "-shared")


def compiled_nlp(nlp: dict, name: str, plugin: str, options: dict, flags=JIT_FLAGS) -> str | None:
    """Shared library with the NLP callbacks that solver ``plugin`` asks for, compiled once per structure.

    The cache key hashes the serialized ``(x, p) -> (f, g)`` expressions with the plugin, the
    flags and CasADi's version. On a miss, CasADi generates the C source of the callbacks in
    the signatures ``plugin`` uses (``generate_dependencies`` of a solver of that plugin:
    ``nlp_f``, ``nlp_g``, ``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l``) and gcc compiles it
    into :func:`jit_cache_dir`, so the compilation (one to two minutes for 2 teams x 3,
    H = 20) happens once per structure on a machine. Returns the library's path, or None without a compiler or
    on any error (the caller then uses CasADi's virtual machine).
    """
    cc = compiler_available()
    if cc is None:
        return None
    cache = jit_cache_dir()
    try:
        cache.mkdir(parents=True, exist_ok=True)
        # The callbacks are determined by f, g, the plugin and CasADi's version: key the cache on
        # the serialized expressions, so a hit costs no code generation.
        oracle = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
        key = hashlib.sha256(oracle.serialize().encode() + repr((flags, plugin, ca.__version__)).encode()).hexdigest()[:16]
        target = cache / f"{name}_{key}.so"
        if target.exists():
            return str(target)
        gen = ca.nlpsol(name, plugin, nlp, options)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            cwd = os.getcwd()
            os.chdir(tmp)  # generate_dependencies writes into the working directory
            try:
                gen.generate_dependencies(f"{name}.c")
            finally:
                os.chdir(cwd)
            t0 = time.perf_counter()
            subprocess.run([cc, *flags, f"{name}.c", "-o", "out.so", "-lm"], cwd=tmp, check=True, capture_output=True)
            os.replace(Path(tmp, "out.so"), target)  # atomic: a concurrent build sees all or nothing
            log.info("compiled %s (%s) in %.1f s -> %s", name, plugin, time.perf_counter() - t0, target)
            return str(target)
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        log.info("JIT of %s unavailable (%s): using CasADi's virtual machine", name, exc)
        return None
