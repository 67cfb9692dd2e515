"""The receding-horizon NLP: its construction, once per structure, and its variable layout.

Decision variables are the headings of every UAV at ``H`` planning nodes; the turn between
nodes is bounded by ``m * turn_rate * T`` for a node of ``m`` steps, and positions follow
the constant-rate arc of ``m`` chords of length ``v T``, so constant speed and the turn
limit hold by construction (with ``m = 1``: ``p_k = p_{k-1} + v T [cos psi_k, sin psi_k]``).
By default the first 40 % of the nodes are single steps and the rest blocks of 4 and 8
steps (move blocking, :func:`default_blocks`): 20 nodes look 80 s ahead.

The objective is, for each team,

``log det(fim_prior + sum_k m_k Phi_H(p_k) + M Phi_H(p_H))
  + w / span * sum_k m_k [ -log sum_j r_jk^beta + soft factors_k ]``

built from the same CasADi expressions as :mod:`models` (see
:mod:`planner.steering.horizon` for what the terms stand for). Hard constraints: every node
outside the team's hard radius (plus the keep-out margin) of its current estimate, every
constrained pair of UAVs at least ``min_separation`` apart at every node, and optionally
every threat a hard keep-out circle of radius kappa.

The NLP is multiple-shooting with the information matrices lifted into variables, which
keeps the Hessian block-sparse. It is built once per structure (team sizes, sensor pattern,
blocks, threat count, constrained UAVs and pairs); positions, headings, estimates, prior
information and every tuning number are parameters. The functions after :func:`_build`
convert between the NLP's flat vectors and per-node arrays.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from models.objective import log_det_sx, range_force_sx, soft_factors_sx

from .nlp_geometry import geometry_rows
from .nlp_parameters import Rows, is_masked, mask_nodes, parameter_symbols

log = logging.getLogger(__name__)

DEFAULT_IPOPT = {
    "tol": 1e-4,
    "acceptable_tol": 1e-3,
    "max_iter": 200,
    "print_level": 0,
    "sb": "yes",
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    "mu_init": 1e-3,
    "constr_viol_tol": 1e-6,
    # A plan is due every T = 1 s: a solve that runs long falls back to the myopic step.
    "max_wall_time": 0.5,
    # AMD ordering in MUMPS: the same iterations in less time. Fig. 1a, seed 0, warm calls of
    # steps 1-150 / 1301-1450, load 2.5-3.8: median 11.9 -> 10.4 ms (p90 36 -> 15 ms) on the
    # approach, 77 -> 72 ms (p90 126 -> 93 ms) on the circles. The adaptive barrier update
    # ("mu_strategy": "adaptive") halved the iterations on the circles, but its points pass
    # the turn limit by up to 1e-8 rad (IPOPT's bound relaxation), which plans must not.
    "mumps_pivot_order": 0,
}


KM = 1000.0  # the NLP works in kilometres; the models take metres


@dataclass(frozen=True)
class _Problem:
    solver: ca.Function
    objective: ca.Function  # (x, p) -> objective to maximise
    constraints: ca.Function  # (x, p) -> g
    evaluate: ca.Function  # (x, p) -> (objective, g)
    information: ca.Function  # (x, p) -> lifted information entries consistent with the trajectory
    n_x: int
    n_g: int
    n_uavs: int
    horizon: int
    n_teams: int
    lbg: np.ndarray
    ubg: np.ndarray
    build_time: float
    n_escape: int = 0  # rows of node 1's escape circles, between the nodes' rows and the information's

    @property
    def per_step_x(self) -> int:
        return 3 * self.n_uavs

    @property
    def per_step_g(self) -> int:
        return (self.n_g - 3 * self.n_teams - self.n_escape) // self.horizon


@lru_cache(maxsize=64)
def _build(team_sensors, n_threats: int, blocks: tuple[int, ...], geometry_counts: tuple, ipopt_items: tuple, keep_uavs=None, sep_pairs=None,
           escape_pairs=None, criterion: str = "sum") -> _Problem:
    """Multiple-shooting NLP with the information matrices lifted into variables.

    Variables, step by step: headings ``psi`` (U), east and north positions (U each, km);
    then the normalised information entries ``(a, b, c)`` of each team. Lifting the
    information keeps the Hessian of the Lagrangian block-sparse (each step's FIM depends on
    that step's positions only), which makes each IPOPT iteration cheap. ``geometry_counts``
    (``(name, count)`` pairs of :meth:`~planner.steering.nlp_geometry.Geometry.counts`) is the
    capacity of the hard circles, no-fly pieces and operating area, whose geometry is a
    parameter appended to the others (:func:`~planner.steering.nlp_geometry.geometry_rows`).
    A team whose kinds are :data:`~planner.steering.nlp_parameters.MASKED` measures node
    by node the kinds of the parameters' masks, as in
    :func:`~planner.steering.stagewise_nlp.build_stagewise`. ``criterion``: the information
    term, as :func:`~planner.steering.stagewise_dynamics.stagewise_objective`'s (``"steps"``:
    the lifted entries, still the sum, leave the objective).
    """
    t0 = time.perf_counter()
    sizes = [len(s) for s in team_sensors]
    U, N, Hn = sum(sizes), len(sizes), len(blocks)
    keep_uavs, sep_pairs, escape_pairs = _constrained(U, keep_uavs, sep_pairs, escape_pairs)
    counts = dict(geometry_counts)
    sym = parameter_symbols(U, N, n_threats, counts, mask_nodes(team_sensors, Hn))
    S_m, step, weights = sym.S_m, sym.step, sym.weights
    S = S_m / KM
    inflation = _inflation(step, blocks)

    psi = [ca.SX.sym(f"psi_{k}", U) for k in range(Hn)]
    X = [ca.SX.sym(f"x_{k}", U) for k in range(Hn)]
    Y = [ca.SX.sym(f"y_{k}", U) for k in range(Hn)]
    lifted = [ca.SX.sym(f"info_{i}", 3) for i in range(N)]

    rows, team_of = _team_rows(sizes)
    objective = ca.SX(0)
    info_sum = [sym.priors[:, 2 * i : 2 * i + 2] for i in range(N)]
    out = Rows()
    add = out.add

    for k in range(Hn):
        Pk = ca.horzcat(X[k], Y[k])
        prev_psi = sym.psi0 if k == 0 else psi[k - 1]
        prev_x = sym.p0[:, 0] if k == 0 else X[k - 1]
        prev_y = sym.p0[:, 1] if k == 0 else Y[k - 1]
        m = int(blocks[k])
        add(psi[k] - prev_psi, -np.inf, np.inf)  # bounds (m * max_turn) set at solve time
        # A node of m steps turns at a constant rate: an exact arc of m chords.
        rate = (psi[k] - prev_psi) / m
        add(X[k] - prev_x - step * sum(ca.cos(prev_psi + s * rate) for s in range(1, m + 1)), 0.0, 0.0)
        add(Y[k] - prev_y - step * sum(ca.sin(prev_psi + s * rate) for s in range(1, m + 1)), 0.0, 0.0)
        for i, (fim, shaping) in enumerate(_team_terms(Pk, rows, team_sensors, sym, k)):
            gathered, value = _node_information(sym, Pk, rows, team_sensors, i, fim, blocks, k, criterion)
            info_sum[i] = info_sum[i] + gathered
            objective += value + weights[i] * m * shaping / sum(blocks)
        for block in _clearances(X[k], Y[k], S, sym.radii, team_of, keep_uavs, sep_pairs, sym.min_sep):
            add(block, 1.0, np.inf)
        for expr, lo, hi in geometry_rows(X[k], Y[k], inflation[k], sym.geometry, counts):
            add(expr, lo, hi)
    # Node 1 keeps its escape circles (the safety layer's certification), after every node's rows.
    n_escape = 0
    for expr, lo, hi in sym.escape_rows(X[0], Y[0], psi[0], S, team_of, keep_uavs, escape_pairs, counts):
        add(expr, lo, hi)
        n_escape += int(expr.numel())
    consistent = []
    for i in range(N):
        F = info_sum[i] / sym.scales[i]
        entries = ca.vertcat(F[0, 0], F[0, 1], F[1, 1])
        consistent.append(entries)
        add(lifted[i] - entries, 0.0, 0.0)
        a, b, c = lifted[i][0], lifted[i][1], lifted[i][2]
        if criterion == "sum":
            objective += ca.log(a * c - b * b)

    x = ca.vertcat(*[ca.vertcat(psi[k], X[k], Y[k]) for k in range(Hn)], *lifted)
    problem = _lifted_problem(x, sym.vector(), objective, consistent, out, ipopt_items, U=U, N=N, Hn=Hn, n_escape=n_escape)
    object.__setattr__(problem, "build_time", time.perf_counter() - t0)
    log.info("built horizon NLP (U=%d, H=%d, %d variables, %d constraints) in %.2f s", U, Hn, problem.n_x, problem.n_g, problem.build_time)
    return problem


def _lifted_problem(x, p, objective, consistent, rows, ipopt_items, *, U, N, Hn, n_escape) -> _Problem:
    """The lifted NLP of variables ``x``, parameters ``p``, the objective and the rows, with its solver and functions."""
    g = ca.vertcat(*rows.g)
    opts = {"ipopt": dict(ipopt_items), "print_time": False, "error_on_fail": False}
    solver = ca.nlpsol("horizon_nlp", "ipopt", {"x": x, "p": p, "f": -objective, "g": g}, opts)
    return _Problem(
        solver=solver,
        objective=ca.Function("horizon_objective", [x, p], [objective], ["x", "p"], ["objective"]),
        constraints=ca.Function("horizon_constraints", [x, p], [g], ["x", "p"], ["g"]),
        evaluate=ca.Function("horizon_evaluate", [x, p], [objective, g], ["x", "p"], ["objective", "g"]),
        information=ca.Function("horizon_information", [x, p], [ca.vertcat(*consistent)], ["x", "p"], ["information"]),
        n_x=int(x.numel()),
        n_g=int(g.numel()),
        n_uavs=U,
        horizon=Hn,
        n_teams=N,
        lbg=np.array(rows.lbg, dtype=float),
        ubg=np.array(rows.ubg, dtype=float),
        build_time=0.0,
        n_escape=n_escape,
    )


def _node_information(sym, Pk, rows, team_sensors, i: int, fim, blocks, k: int, criterion: str) -> tuple:
    """Team ``i``'s information gathered at node ``k`` (of FIM ``fim``) and its objective term (``criterion="steps"``; else 0).

    ``m`` measurements counted at the node (the arc's end), and the terminal ones at the last
    (a masked team's of the terminal masks).
    """
    m, last = int(blocks[k]), k == len(blocks) - 1
    if not last:
        terminal, gathered = None, m * fim
    elif is_masked(team_sensors[i]):
        terminal = sym.team_fim(KM * Pk[rows[i], :], i, rows[i], team_sensors[i], len(blocks))
        gathered = m * fim + sym.tail * terminal
    else:
        terminal, gathered = fim, (m + sym.tail) * fim
    if criterion != "steps":
        return gathered, 0
    value = m * log_det_sx(fim / sym.scales[i])[0] + (0 if terminal is None else sym.tail * log_det_sx(terminal / sym.scales[i])[0])
    return gathered, value / (sum(blocks) + sym.tail)


def _team_terms(Pk, rows, team_sensors, sym, node: int) -> list:
    """Per team at node ``node`` (positions ``Pk`` in km): its hybrid FIM and its shaping terms.

    The shaping terms are the range force of eq. (8) and the soft factors of eq. (19), the
    other teams' UAVs counting in the collision factors.
    """
    U = Pk.shape[0]
    S = sym.S_m / KM
    out = []
    for i, sensors in enumerate(team_sensors):
        others = [r for r in range(U) if r not in rows[i]]
        other = Pk[others, :] if others else ca.SX(0, 2)
        P_i = Pk[rows[i], :]
        fim = sym.team_fim(KM * P_i, i, rows[i], sensors, node)
        shaping = -range_force_sx(P_i, S[i, :].T, sym.betas[i]) + soft_factors_sx(P_i, sym.centers, sym.kappas, other, sym.rho)
        out.append((fim, shaping))
    return out


def _clearances(x, y, S, radii, team_of, keep_uavs, sep_pairs, min_sep) -> list:
    """The keep-out and separation rows of one node, each as ``(distance / limit)^2 >= 1``.

    Keep-out of the constrained UAVs from their team's estimate, separation of the
    constrained pairs.
    """
    blocks = []
    keep = [((x[j] - S[int(team_of[j]), 0]) ** 2 + (y[j] - S[int(team_of[j]), 1]) ** 2) / radii[j] ** 2 for j in keep_uavs]
    if keep:
        blocks.append(ca.vertcat(*keep))
    sep = [((x[a] - x[b]) ** 2 + (y[a] - y[b]) ** 2) / min_sep**2 for a, b in sep_pairs]
    if sep:
        blocks.append(ca.vertcat(*sep))
    return blocks


def _within(x, g, lbg, ubg, tol: float = 1e-5) -> bool:
    """``x`` finite and the constraint values ``g`` within their bounds (scaled constraints)."""
    return bool(np.all(np.isfinite(x)) and np.all(np.isfinite(g)) and np.all(g >= lbg - tol) and np.all(g <= ubg + tol))


def _all_pairs(n: int) -> tuple[tuple[int, int], ...]:
    return tuple((a, b) for a in range(n) for b in range(a + 1, n))


def _constrained(U: int, keep_uavs, sep_pairs, escape_pairs) -> tuple:
    """The constrained UAVs, separated pairs and escape pairs of an NLP, defaults filled in (all; the separated pairs)."""
    keep_uavs = tuple(range(U)) if keep_uavs is None else tuple(keep_uavs)
    sep_pairs = _all_pairs(U) if sep_pairs is None else tuple(sep_pairs)
    escape_pairs = sep_pairs if escape_pairs is None else tuple(escape_pairs)
    return keep_uavs, sep_pairs, escape_pairs


def _team_rows(sizes) -> tuple[list, np.ndarray]:
    """Each team's UAV indices, and each UAV's team, of teams of ``sizes`` UAVs."""
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    rows = [list(range(int(a), int(b))) for a, b in zip(bounds[:-1], bounds[1:])]
    return rows, np.repeat(np.arange(len(sizes)), sizes)


def _inflation(step, blocks) -> list:
    """Per node, km: the margin its geometry rows add (:func:`~planner.steering.nlp_geometry.geometry_rows`), half the longer of its two blocks' flown length."""
    ext = list(blocks) + [blocks[-1]]
    return [step * max(ext[k], ext[k + 1]) / 2 for k in range(len(blocks))]


def default_blocks(horizon: int) -> tuple[int, ...]:
    """Steps per planning node: the first 40 % one step each, then 4 and 8 steps (move blocking).

    For ``horizon = 20`` this is eight 1-step nodes, six 4-step and six 8-step nodes: the plan
    looks 80 s ahead with 20 nodes, far enough to see a loop of the turn-rate limit (72 s at
    5 deg/s) that a 20-step plan cannot. ``blocks=(1,) * H`` plans every step.
    """
    fine = max(1, int(round(0.4 * horizon)))
    rest = horizon - fine
    return (1,) * fine + (4,) * (rest // 2) + (8,) * (rest - rest // 2)


def node_states(blocks, step_length: float, P, headings, step_psi) -> tuple[np.ndarray, np.ndarray]:
    """Node headings (H, U) sampled from per-step headings and node positions (H, U, 2) by the NLP's arcs."""
    ends = np.cumsum(blocks) - 1
    node_psi = step_psi[ends]
    pos = np.zeros(node_psi.shape + (2,))
    prev_p, prev_psi = np.asarray(P, dtype=float), np.asarray(headings, dtype=float)
    for k, m in enumerate(blocks):
        rate = (node_psi[k] - prev_psi) / m
        arc = prev_psi[None, :] + np.arange(1, m + 1)[:, None] * rate[None, :]
        prev_p = prev_p + step_length * np.stack([np.cos(arc).sum(0), np.sin(arc).sum(0)], axis=1)
        pos[k] = prev_p
        prev_psi = node_psi[k]
    return node_psi, pos


def step_headings(blocks, headings, node_psi) -> np.ndarray:
    """Per-step headings (span, U) of a node plan (constant turn rate within a node)."""
    blocks = np.asarray(blocks)
    node_psi = np.asarray(node_psi, dtype=float)[: blocks.size]
    # Each step's node k, its index q = 1..m within the node, the node's start heading and rate.
    node = np.repeat(np.arange(blocks.size), blocks)
    q = np.arange(node.size) - (np.cumsum(blocks) - blocks)[node] + 1
    prev = np.concatenate([np.asarray(headings, dtype=float)[None], node_psi[:-1]])
    rate = (node_psi - prev) / blocks[:, None]
    return prev[node] + q[:, None] * rate[node]


def pack(problem: _Problem, psi: np.ndarray, pos: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The NLP variable vector of node headings (H, U) and positions (H, U, 2), m; lifted information consistent."""
    steps = np.concatenate([psi[:, :, None], pos / KM], axis=2)  # (H, U, 3) -> psi, x, y per step
    return consistent(problem, np.concatenate([steps.transpose(0, 2, 1).reshape(-1), np.zeros(3 * problem.n_teams)]), p)


def consistent(problem: _Problem, x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``x`` (changed in place) with its lifted information entries exactly what its trajectory gathers."""
    x[-3 * problem.n_teams :] = np.array(problem.information(x, p)).ravel()
    return x


def unpack(problem: _Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node headings (H, U) and positions (H, U, 2), m, of an NLP variable vector."""
    U, Hn = problem.n_uavs, problem.horizon
    steps = x[: 3 * U * Hn].reshape(Hn, 3, U)
    return steps[:, 0, :], np.stack([steps[:, 1, :], steps[:, 2, :]], axis=2) * KM


def turn_bounds(problem: _Problem, blocks, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """Constraint bounds with each node's turn limited to ``m * max_turn`` (m its steps)."""
    lbg, ubg = problem.lbg.copy(), problem.ubg.copy()
    per = problem.per_step_g
    for k, m in enumerate(blocks):
        lbg[k * per : k * per + problem.n_uavs] = -m * max_turn
        ubg[k * per : k * per + problem.n_uavs] = m * max_turn
    return lbg, ubg


def shift_steps(v: np.ndarray, per_node: int, blocks) -> np.ndarray:
    """Shift a node-major vector (multipliers) by one step; the tail is kept.

    Single-step nodes move up by one node; a longer node moves by a fraction of itself
    only, so its multipliers stay where they are.
    """
    horizon = len(blocks)
    body, tail = v[: per_node * horizon], v[per_node * horizon :]
    nodes = body.reshape(horizon, per_node).copy()
    fine = next((k for k, m in enumerate(blocks) if m > 1), horizon)
    if fine > 1:
        nodes[: fine - 1] = nodes[1:fine]
    return np.concatenate([nodes.ravel(), tail])
