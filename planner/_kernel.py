"""Calling compiled CasADi functions through preallocated buffers.

A plain call with numpy arguments spends tens of microseconds converting them; writing the
numbers into buffers that the function reads in place costs about one. Used on the hot
paths (the planning step, the estimator). A kernel's buffers are its own: do not call one
kernel from two threads at once.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import casadi as ca
import numpy as np

from models._checks import COMPILED_CACHE_SIZE

_THREAD = threading.local()


class BufferedFunction:
    """``f(*args) -> tuple of arrays`` for a :class:`casadi.Function` with dense inputs and outputs.

    Arguments are copied in column-major order (CasADi's), outputs come back with the
    function's output shapes (vectors as 1-D arrays). Outputs are fresh copies.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._args = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._outs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._shapes = []
        for i in range(function.n_out()):
            rows, cols = function.size_out(i)
            self._shapes.append((rows,) if cols == 1 else (rows, cols))
        for i in range(function.n_in()):
            if function.nnz_in(i) != function.numel_in(i):
                raise ValueError(f"input {function.name_in(i)} of {function.name()} is sparse; BufferedFunction needs dense inputs")
        try:
            self._buffer, self._eval = function.buffer()
        except AttributeError:  # an older CasADi without Function.buffer: plain calls
            self._buffer = self._eval = None
            return
        for i, arg in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(arg))
        for i, out in enumerate(self._outs):
            self._buffer.set_res(i, memoryview(out))

    def stats(self) -> dict:
        """The function's statistics of the last call through this kernel.

        A kernel evaluates in its own memory of the function, so ``function.stats()`` does
        not see its calls.
        """
        return self.function.stats() if self._buffer is None else self._buffer.stats()

    def set(self, index: int, value) -> None:
        """Write input ``index`` once (for inputs that stay the same between calls)."""
        self._args[index][:] = np.asarray(value, dtype=float).ravel(order="F")

    def __call__(self, *args) -> tuple[np.ndarray, ...]:
        """Evaluate with ``args`` for the first ``len(args)`` inputs; the rest keep what :meth:`set` wrote."""
        for buf, arg in zip(self._args, args):
            buf[:] = np.asarray(arg, dtype=float).ravel(order="F")
        if self._eval is None:
            res = self.function(*[a for a in self._args])
            res = res if isinstance(res, (list, tuple)) else [res]
            return tuple(np.array(r).reshape(s, order="F") if len(s) == 2 else np.array(r).ravel() for r, s in zip(res, self._shapes))
        self._eval()
        return tuple(out.reshape(shape, order="F").copy() for out, shape in zip(self._outs, self._shapes))


def thread_kernels(cache: str, key, build):
    """The calling thread's ``build()`` for ``key`` in its cache named ``cache``, built on first use.

    For kernels (:class:`BufferedFunction`): their buffers must not be shared between threads,
    so every thread keeps its own. At most ``COMPILED_CACHE_SIZE`` keys per cache (a dynamic
    team has up to 3^K sensor combinations; least recently used first out).
    """
    caches = getattr(_THREAD, "caches", None)
    if caches is None:
        caches = _THREAD.caches = {}
    kept = caches.setdefault(cache, OrderedDict())
    kernels = kept.get(key)
    if kernels is None:
        kernels = kept[key] = build()
        while len(kept) > COMPILED_CACHE_SIZE:
            kept.popitem(last=False)
    else:
        kept.move_to_end(key)
    return kernels
