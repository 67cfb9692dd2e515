"""The stage-wise NLP's compiled callbacks: compiled now, in the background, and switched to when built.

:class:`CompiledCallbacks` is the part of
:class:`~planner.steering.stagewise_nlp.StagewiseNLP` that finds a solver's compiled
library (:mod:`planner.steering.jit`): with ``jit=True`` compiled on first use (waiting),
with ``jit="auto"`` taken from the cache or built in the background while the solver runs in
CasADi's virtual machine, then switched to (:meth:`CompiledCallbacks._switch_when_built`);
:meth:`CompiledCallbacks.compile` builds it now, whatever the planner's ``jit``.
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path

import casadi as ca

from .jit import background_build, compiled_nlp, compiler_available, library_path

log = logging.getLogger("planner.steering.stagewise_nlp")

BUILD_POLL = 1.0
"""How often (s) a solver waiting for a background build (``jit="auto"``) looks for its library."""


class CompiledCallbacks:
    """Compiled solver callbacks of a stage-wise NLP (its ``structure``, ``jit_requested``, ``jit_libraries``, ``jit_pending``, ``solvers``, ``memo``)."""

    def _label(self, name: str) -> str:
        return f"horizon_stagewise_{hashlib.sha256(repr(self.structure).encode()).hexdigest()[:10]}_{name}"

    def compile(self, name: str = "fatrop", options: dict | None = None, before=None) -> tuple[str | None, bool]:
        """Compile solver ``name``'s callbacks into the cache now and wait: ``(library path or None without a compiler, it was in the cache)``.

        What ``jit="auto"`` would compile in the background on first use
        (``RecedingHorizonPlanner.compile``, ``uavplan compile``). ``before(cached)``, if
        given, is called once the cache has been looked in, before any compilation. A
        planner that asked for compiled callbacks (``jit`` True or ``"auto"``) uses them
        from its next solve.
        """
        source, opts = self._solver_inputs(name, options)
        label = self._label(name)
        cached = compiler_available() is not None and library_path(source, label, name).exists()
        if before is not None:
            before(cached)
        path = compiled_nlp(source, label, name, opts)
        if path is not None and self.jit_requested and self.jit_libraries.get(name) is None:
            self.jit_libraries.pop(name, None)
            self.jit_pending[name] = [Path(path), 0.0]  # the next solver() call switches to it
        return path, cached

    def _library(self, name: str, source: dict, opts: dict) -> str | None:
        """The compiled callbacks of solver ``name`` (first call: compiled, or with ``jit="auto"`` a background build started); None meanwhile or without them."""
        if name not in self.jit_libraries:
            label = self._label(name)
            if self.jit_requested == "auto":
                target = background_build(source, label, name, opts)
                ready = target is not None and target.exists()
                self.jit_libraries[name] = str(target) if ready else None
                if target is not None and not ready:
                    self.jit_pending[name] = [target, time.monotonic() + BUILD_POLL]
            else:
                self.jit_libraries[name] = compiled_nlp(source, label, name, opts)
        return self.jit_libraries[name]

    def _switch_when_built(self, name: str) -> None:
        """Where a background build of solver ``name``'s library has finished (looked for every :data:`BUILD_POLL` s): drop its solvers in the virtual machine, so the next is built on the library."""
        pending = self.jit_pending.get(name)
        if pending is None or time.monotonic() < pending[1]:
            return
        if not pending[0].exists():
            pending[1] = time.monotonic() + BUILD_POLL
            return
        del self.jit_pending[name]
        self.jit_libraries[name] = str(pending[0])
        dropped = {id(self.solvers.pop(k)) for k in [k for k in self.solvers if k[0] == name]}
        for key in [k for k in self.memo if k[0] == "kernel" and isinstance(k[1], tuple) and k[1][:1] == ("solver",) and k[1][1] in dropped]:
            del self.memo[key]
        log.info("compiled callbacks of the %s solver ready: %s", name, pending[0])

    def _on_library(self, name: str, library: str, opts: dict):
        """Solver ``name`` on the compiled ``library``; None where the library does not load (then never tried again: the virtual machine)."""
        try:
            return ca.nlpsol(f"horizon_stagewise_{name}", name, library, {k: v for k, v in opts.items() if k != "expand"})
        except RuntimeError as exc:
            log.warning("compiled callbacks %s do not load (%s): CasADi's virtual machine instead", library, " ".join(str(exc).split())[:200])
            self.jit_libraries[name] = None
            return None
