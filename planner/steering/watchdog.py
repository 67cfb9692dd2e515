"""fatrop solves with a time limit: in a child process, given up (the child killed) when the limit passes.

fatrop 1.1.8 can stay in its inertia correction without end (README, "Known defect"), no
option bounds it, and CasADi's interface offers no callback to stop it from outside. With
``RecedingHorizonPlanner(..., solve_timeout=T)`` every fatrop solve runs in a child process
that holds the same NLPs (built there from the structure, JIT libraries from the disk cache);
a solve that has not returned after ``T`` seconds is given up: the child is killed, the
solve reports :data:`TIMEOUT_STATUS` (nothing accepted, so the planner goes on to its rescue,
whose relaxed fatrop retry from the same start is skipped, and IPOPT or the myopic step) and
the next solve starts a new child. Building an NLP in the child
(once per structure and child) is not counted against the limit.

The child is ``python -c`` on this interpreter (no ``multiprocessing``: a script without a
``__main__`` guard works), talking pickles over its stdin and stdout (POSIX ``select`` for the
limit). The price is a copy of the arguments and results through the pipes per solve (a few
kB) and the NLPs built in both processes; the numbers are the same as in-process (tested).
"""

from __future__ import annotations

import logging
import os
import pickle
import select
import struct
import subprocess
import sys

import numpy as np

log = logging.getLogger(__name__)

TIMEOUT_STATUS = "Timeout (watchdog)"
PREPARE_LIMIT = 900.0
"""s: the longest the child may take to start, or to build an NLP and its solver (a JIT compilation included)."""


def _write(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _read_exactly(fd: int, n: int) -> bytes:
    chunks, left = [], n
    while left:
        chunk = os.read(fd, left)
        if not chunk:
            raise EOFError("the watchdog's child closed its output")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _read(fd: int):
    (n,) = struct.unpack("<Q", _read_exactly(fd, 8))
    return pickle.loads(_read_exactly(fd, n))


def _serve() -> None:
    """The child's loop on its stdin / stdout: ``("prepare", key, args, options)`` builds, ``("solve", key, inputs)`` solves."""
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything the solvers print goes to stderr, not into the protocol
    from planner.steering.stagewise_nlp import build_stagewise

    _write(out, ("ok", "ready"))
    kernels = {}
    fd = sys.stdin.buffer.fileno()
    while True:
        try:
            message = _read(fd)
        except EOFError:
            return
        op, key = message[0], message[1]
        try:
            if op == "prepare":
                problem = build_stagewise(**message[2])
                kernels[key] = problem.solver_kernel("fatrop", message[3])
                _write(out, ("ok", problem.jit_used("fatrop")))
            else:
                kernel = kernels[key]
                result = [np.array(o, dtype=float) for o in kernel(*message[2])]
                _write(out, ("ok", (result, kernel.stats())))
        except Exception as exc:  # reported to the parent, which raises it
            _write(out, ("error", f"{type(exc).__name__}: {exc}"))


class SolveWatchdog:
    """One child process that solves every fatrop NLP of a planner, each solve within ``timeout`` seconds."""

    def __init__(self, timeout: float):
        self.timeout = float(timeout)
        self.timeouts = 0  # solves given up
        self.last_timed_out = False  # the last solve was given up
        self.starts = 0  # child processes started
        self._process = None
        self._ready: dict = {}  # key -> whether the child's solver uses JIT

    def kernel(self, problem, options: dict) -> "RemoteKernel":
        """The fatrop kernel of ``problem`` (:meth:`~planner.steering.stagewise_nlp.StagewiseNLP.solver_kernel`) in the child."""
        return RemoteKernel(self, problem, options)

    def close(self) -> None:
        """End the child (a new one starts at the next solve)."""
        self._kill()

    def __del__(self):
        self._kill()

    def __getstate__(self) -> dict:
        """Pickled (a Monte Carlo worker's planner): the limit only; the copy starts its own child."""
        return {"timeout": self.timeout}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["timeout"])

    def _start(self) -> None:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        self._process = subprocess.Popen([sys.executable, "-c", "from planner.steering.watchdog import _serve; _serve()"],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self.starts += 1
        self._ready = {}
        if self._receive(PREPARE_LIMIT, "start") is None:
            self._kill()
            raise RuntimeError(f"the watchdog's child did not start within {PREPARE_LIMIT:g} s")

    def _kill(self) -> None:
        process, self._process = getattr(self, "_process", None), None
        self._ready = {}
        if process is not None:
            if process.poll() is None:
                process.kill()
            process.wait()
            for stream in (process.stdin, process.stdout):
                stream.close()

    def _receive(self, limit: float, what: str):
        """``(payload,)`` of the child's next answer, or None where none came within ``limit`` s."""
        fd = self._process.stdout.fileno()
        ready, _, _ = select.select([fd], [], [], limit)
        if not ready:
            return None
        try:
            state, payload = _read(fd)
        except EOFError as exc:
            self._kill()
            raise RuntimeError(f"the watchdog's child ended during a {what}") from exc
        if state == "error":
            self._kill()
            raise RuntimeError(f"fatrop {what} in the watchdog's child failed: {payload}")
        return (payload,)

    def prepare(self, key, args: dict, options: dict) -> bool:
        """Build ``key``'s NLP and solver in the child (started if need be); whether it uses JIT."""
        if self._process is None or self._process.poll() is not None:
            self._kill()
            self._start()
        if key not in self._ready:
            _write(self._process.stdin, ("prepare", key, args, options))
            got = self._receive(PREPARE_LIMIT, "build")
            if got is None:
                self._kill()
                raise RuntimeError(f"the watchdog's child did not build the NLP within {PREPARE_LIMIT:g} s")
            self._ready[key] = bool(got[0])
        return self._ready[key]

    def solve(self, key, inputs: tuple):
        """``(outputs, stats)`` of one solve, or None where it took longer than the limit (the child is then killed)."""
        _write(self._process.stdin, ("solve", key, inputs))
        got = self._receive(self.timeout, "solve")
        self.last_timed_out = got is None
        if got is None:
            self.timeouts += 1
            log.warning("fatrop solve given up after %.3g s (watchdog); restarting its process", self.timeout)
            self._kill()
            return None
        return got[0]


class RemoteKernel:
    """A solver kernel's interface (``kernel(x0, p, lbx, ubx, lbg, ubg)``, ``stats()``) over :class:`SolveWatchdog`.

    ``timed_out``: the last call was given up; its outputs are then the start and Nones (the
    caller returns before reading them).
    """

    def __init__(self, watchdog: SolveWatchdog, problem, options: dict):
        self.watchdog = watchdog
        self.args = {**problem.structure, "jit": problem.jit_requested}
        self.options = dict(options or {})
        self.key = (repr(sorted(self.args.items())), repr(sorted(self.options.items())))
        self.timed_out = False
        self.jit = False
        self._stats: dict = {}

    def __call__(self, x0, p, lbx, ubx, lbg, ubg) -> tuple:
        self.jit = self.watchdog.prepare(self.key, self.args, self.options)
        inputs = tuple(np.asarray(a, dtype=float).ravel() for a in (x0, p, lbx, ubx, lbg, ubg))
        got = self.watchdog.solve(self.key, inputs)
        self.timed_out = got is None
        if self.timed_out:
            self._stats = {"iter_count": 0}
            return (inputs[0].copy(),) + (None,) * 5
        out, self._stats = got
        return tuple(out)  # the shapes of the child's kernel's outputs

    def stats(self) -> dict:
        return self._stats
