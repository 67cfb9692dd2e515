"""Row weights of the stage-wise NLP: a dual warm start for a solver that takes none.

fatrop starts every inequality multiplier at 1 and takes no multipliers from its caller
(CasADi's interface ignores ``lam_g0``). On the keep-out circles the active rows' multipliers
are far from 1 (in the units of the scaled rows), and the interior point spends most of its
iterations finding them. Multiplying row ``i`` by a weight ``w_i > 0`` leaves the NLP's
solutions where they are and divides its multiplier by ``w_i``; with ``w_i = |lambda_i|``
of the previous solve (in the unweighted units), fatrop's initial multiplier of 1 *is* the
previous multiplier. The fatrop solver therefore solves ``g * w <= bounds * w`` with the
weights as extra parameters (:func:`weighted_nlp`), and the planner passes the previous
solve's multipliers (:func:`row_weights`).

Weights are clipped into :data:`WEIGHT_RANGE`: never below 1, so that a weighted row within
fatrop's ``constr_viol_tol`` of its weighted bound is within it unweighted too (and the
inactive rows, multipliers near 0, keep today's scaling); at most 1e3. Equality rows (the
dynamics) keep weight 1. Measured on replayed warm calls of the fig1a run (60 consecutive
circle calls, no JIT): 22.8 -> 12.1 iterations on average (median 20 -> 10); 40 approach
calls: 4 iterations either way.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

WEIGHT_RANGE = (1.0, 1e3)


def weighted_nlp(nlp: dict, control_index) -> dict:
    """``nlp`` with its rows multiplied by weights ``w`` and a proximal term on its controls.

    Parameters appended to ``p``: ``n_g`` row weights ``w``, then the reference controls
    ``u_ref`` and the proximal weights ``rho`` (one per control, in the order of
    ``control_index.ravel()``); the objective (minimised) gains
    ``sum(rho / 2 * (u - u_ref)**2)``.
    """
    w = ca.SX.sym("row_weight", nlp["g"].numel())
    ci = np.asarray(control_index).ravel().tolist()
    u_ref = ca.SX.sym("control_reference", len(ci))
    rho = ca.SX.sym("proximal_weight", len(ci))
    f = nlp["f"] + 0.5 * ca.dot(rho, (nlp["x"][ci] - u_ref) ** 2)
    return {"x": nlp["x"], "p": ca.vertcat(nlp["p"], w, u_ref, rho), "f": f, "g": nlp["g"] * w}


def row_weights(lam_g, equality) -> np.ndarray:
    """The weights of the rows from a previous solve's (unweighted) multipliers ``lam_g``: ``|lam_g|`` clipped into :data:`WEIGHT_RANGE`, 1 for equalities.

    Multipliers that are missing (None or zeros: the first call, a retry) or not finite give
    weight 1, the unweighted rows.
    """
    if lam_g is None:
        return np.ones(len(equality))
    lam = np.nan_to_num(np.abs(np.asarray(lam_g, dtype=float).ravel()), nan=0.0, posinf=0.0)
    w = np.clip(lam, *WEIGHT_RANGE)
    w[np.asarray(equality, dtype=bool)] = 1.0
    return w
