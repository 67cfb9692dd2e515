"""Compiled NLP callbacks: generated C, compiled once per structure and kept on disk.

A horizon NLP's callbacks (objective, constraints, their derivatives, the Hessian of the
Lagrangian) are evaluated by CasADi's virtual machine unless a compiled library of them is
at hand. CasADi generates the C source of the callbacks in the signatures the solver plugin
uses, gcc compiles it (one to two minutes for 2 teams of 3, H = 20), and the library is
cached under :func:`jit_cache_dir`, keyed on the serialized expressions, the plugin, the
flags and CasADi's version, so each structure compiles once per machine.

Two ways to get one (the planner's ``jit``):

* ``jit=True``: :func:`compiled_nlp` compiles on a cache miss and waits for it;
* ``jit="auto"`` (the default): :func:`background_build` returns the library's path at
  once; on a miss it writes the C source and leaves gcc running in a process of its own
  (which outlives the caller), and the solver uses the virtual machine until the library
  appears, then switches to it. The compiled callbacks compute the same numbers as the
  virtual machine (no ``-ffast-math``; a 3000-step Fig. 1a closed loop with and without
  them is identical to the last bit), so when the switch happens changes the speed only.
  ``UAVPLAN_JIT=off`` in the environment makes ``"auto"`` the virtual machine only (the
  test suite sets it, so that it starts no compilations).

Where no compiler works the caller silently keeps the virtual machine (and says so in the
plan and the result metadata).
"""

from __future__ import annotations

import hashlib
import logging
import os
import shlex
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
# faster callbacks (within 3 %) for 1.6x and 1.7x the compilation time. -ffp-contract=off:
# no fused multiply-adds, which gcc would otherwise emit where the target has them (aarch64,
# or x86-64 with -march=native) and which round differently from the virtual machine's
# separate multiply and add; without it the compiled callbacks would not compute the
# virtual machine's numbers everywhere (x86-64 has no FMA by default: the same code there).
JIT_FLAGS = ("-O1", "-fno-math-errno", "-ffp-contract=off", "-fPIC", "-shared")


STALE_BUILD = 1800.0
"""A background build whose lock file is older than this (s) is taken to have died: another may start."""


def auto_jit_enabled() -> bool:
    """Whether ``jit="auto"`` may compile and load libraries: a compiler is present and ``UAVPLAN_JIT`` is not ``off`` / ``0`` / ``no``."""
    if os.environ.get("UAVPLAN_JIT", "").strip().lower() in ("off", "0", "no", "false"):
        return False
    return compiler_available() is not None


def library_path(nlp: dict, name: str, plugin: str, flags=JIT_FLAGS) -> Path:
    """Where the cache keeps the compiled callbacks of ``nlp`` for ``plugin``: keyed on the serialized ``(x, p) -> (f, g)``, the flags, the plugin and CasADi's version."""
    # The callbacks are determined by f, g, the plugin and CasADi's version: key the cache on
    # the serialized expressions, so a hit costs no code generation.
    oracle = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    key = hashlib.sha256(oracle.serialize().encode() + repr((flags, plugin, ca.__version__)).encode()).hexdigest()[:16]
    return jit_cache_dir() / f"{name}_{key}.so"


def _generate(nlp: dict, name: str, plugin: str, options: dict, directory: str) -> None:
    """The C source of the callbacks ``plugin`` asks for, written to ``directory/name.c``."""
    gen = ca.nlpsol(name, plugin, nlp, options)
    cwd = os.getcwd()
    os.chdir(directory)  # generate_dependencies writes into the working directory
    try:
        gen.generate_dependencies(f"{name}.c")
    finally:
        os.chdir(cwd)


def background_build(nlp: dict, name: str, plugin: str, options: dict, flags=JIT_FLAGS) -> Path | None:
    """The path the compiled callbacks will be at (see :func:`compiled_nlp`), compiling them in the background on a miss.

    Returns at once. If the library is not in the cache and no build of it is under way (a
    lock file next to it, younger than :data:`STALE_BUILD`), the C source is generated here
    (about a second) and gcc runs in a session of its own, so it finishes even after this
    process exits; the library appears at the returned path atomically when done. A build
    that failed leaves a ``.failed`` marker and is not retried in the background. None
    without a compiler, after a failed build, or on any error.
    """
    cc = compiler_available()
    if cc is None:
        return None
    try:
        jit_cache_dir().mkdir(parents=True, exist_ok=True)
        target = library_path(nlp, name, plugin, flags)
        failed, lock = target.with_suffix(".failed"), target.with_suffix(".building")
        if target.exists():
            return target
        if failed.exists():
            return None
        try:
            if time.time() - lock.stat().st_mtime < STALE_BUILD:
                return target  # under way in another process
            lock.unlink()
        except FileNotFoundError:
            pass
        try:
            os.close(os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return target  # another process took it just now
        tmp = tempfile.mkdtemp(dir=jit_cache_dir())
        try:
            _generate(nlp, name, plugin, options, tmp)
            q = shlex.quote
            compile_cmd = " ".join(q(a) for a in (cc, *flags, f"{name}.c", "-o", "out.so", "-lm"))
            script = (f"cd {q(tmp)} && {{ {compile_cmd} && mv out.so {q(str(target))} || touch {q(str(failed))}; }}; "
                      f"cd / && rm -rf {q(tmp)} {q(str(lock))}")
            subprocess.Popen(["/bin/sh", "-c", script], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        except Exception:  # nothing started: leave no lock that would make others wait for it
            shutil.rmtree(tmp, ignore_errors=True)
            lock.unlink(missing_ok=True)
            raise
        log.info("compiling %s (%s) in the background -> %s", name, plugin, target)
        return target
    except (OSError, RuntimeError) as exc:
        log.info("JIT of %s unavailable (%s): using CasADi's virtual machine", name, exc)
        return None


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
        target = library_path(nlp, name, plugin, flags)
        if target.exists():
            return str(target)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            _generate(nlp, name, plugin, options, tmp)
            t0 = time.perf_counter()
            subprocess.run([cc, *flags, f"{name}.c", "-o", "out.so", "-lm"], cwd=tmp, check=True, capture_output=True)
            os.replace(Path(tmp, "out.so"), target)  # atomic: a concurrent build sees all or nothing
            log.info("compiled %s (%s) in %.1f s -> %s", name, plugin, time.perf_counter() - t0, target)
            return str(target)
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        log.info("JIT of %s unavailable (%s): using CasADi's virtual machine", name, exc)
        return None
