"""Bounds of the stage-wise horizon NLP beyond its own: the violation of a point, and bounds relaxed to a start.

:func:`violation_of` measures a point against the NLP's bounds (or others); :func:`relaxed_bounds`
gives the bounds a retry solves on when the solver could not meet the true ones from a start
(:meth:`~planner.steering.horizon_forms.StagewiseForm.solve` with ``relax``): the conservative
smooth rows of the geometry that the start violates, moved to where the start is.
"""

from __future__ import annotations

import numpy as np


def relaxed_bounds(nlp, x0, p, backoff: float) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray], int]:
    """Bounds of stage-wise NLP ``nlp`` that the start ``x0`` meets: ``((lbg, ubg), (solver_lbg, solver_ubg), relaxed)``.

    Every smooth geometry row (``nlp.smooth_rows``) that ``x0`` meets with less than
    ``2 backoff`` to spare is moved to ``2 backoff`` beyond ``x0`` (then the solver's bounds,
    tightened by ``backoff``, hold it inside); the other rows (keep-out, separation, the
    dynamics) keep their bounds. ``relaxed``: rows moved.
    """
    g0 = np.array(nlp.constraints(x0, p)).ravel()
    lbg, ubg = nlp.lbg.copy(), nlp.ubg.copy()
    smooth = np.zeros(nlp.n_g, dtype=bool)
    smooth[nlp.smooth_rows] = True
    margin = 2.0 * backoff
    low = smooth & np.isfinite(lbg) & (g0 < lbg + margin)
    high = smooth & np.isfinite(ubg) & (g0 > ubg - margin)
    lbg[low] = np.minimum(lbg[low], g0[low] - margin)
    ubg[high] = np.maximum(ubg[high], g0[high] + margin)
    return (lbg, ubg), tightened(lbg, ubg, nlp.equality, backoff), int(np.count_nonzero(low | high))


def tightened(lbg, ubg, equality, backoff: float) -> tuple[np.ndarray, np.ndarray]:
    """Copies of ``(lbg, ubg)`` with every finite inequality bound moved ``backoff`` inwards (scaled rows)."""
    lbg, ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)
    ineq = ~np.array(equality)
    lbg[ineq & np.isfinite(lbg)] += backoff
    ubg[ineq & np.isfinite(ubg)] -= backoff
    return lbg, ubg


def violation_of(g, nlp, x, lbx=None, ubx=None, bounds=None) -> float:
    """Largest bound violation of ``g`` (unscaled rows; of ``bounds = (lbg, ubg)`` if given, else the NLP's) and of ``x``; inf where not finite."""
    x = np.asarray(x, dtype=float).ravel()
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(x))):
        return np.inf
    lbg, ubg = (nlp.lbg, nlp.ubg) if bounds is None else bounds
    worst = float(np.max(nlp.row_scale * np.maximum(lbg - g, g - ubg), initial=0.0))
    if lbx is not None:
        worst = max(worst, float(np.max(np.maximum(lbx - x, x - ubx), initial=0.0)))
    return worst
