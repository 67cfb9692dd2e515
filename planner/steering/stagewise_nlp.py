"""The receding-horizon NLP in stage-wise form, for fatrop (structure-exploiting) or IPOPT.

This builds the optimal-control problem of :func:`planner.steering.horizon_nlp._build` (same dynamics,
objective and hard constraints) as a chain of stages, each coupled only to the next, which is
the form fatrop's ``structure_detection="auto"`` recognises and solves with a Riccati
recursion instead of a general sparse factorisation. The same NLP can be handed to IPOPT.

Nodes and stages
----------------
Node 0 is the current state (parameters); node ``j = 1..H`` is reached after ``m_j`` steps
(``blocks[j - 1]``, move blocking as in :func:`planner.horizon.default_blocks`).

*Controls* (``U`` per stage, ``k = 0..H-1``): ``u_k``, the heading change of every UAV from
node ``k`` to node ``k + 1``, bounded by ``|u_k| <= m_{k+1} * max_turn`` (simple bounds).

*States* (``3U + 3N`` per node, ``j = 1..H``): east and north positions of every UAV (km),
their headings (rad), and per team the normalised information gathered *before* the node,
``I_j = (fim_prior + sum_{i<j} m_i Phi(p_i)) / fim_scale`` as its three entries
``(a, b, c)`` of the symmetric 2 x 2.

*Dynamics* ``s_{k+1} = F_k(s_k, u_k)``: ``psi_{k+1} = psi_k + u_k``; the positions follow the
constant-rate arc of ``m`` chords of length ``v T``
(``p_{k+1} = p_k + v T sum_{s=1..m} [cos, sin](psi_k + s u_k / m)``); ``I_{k+1} = I_k +
m_k Phi(p_k) / fim_scale`` (``I_1`` is the prior).

*Objective* (maximised; the solvers minimise its negative): per team
``log det(I_H + (m_H + terminal_steps) Phi(p_H) / fim_scale)`` plus
``w / span * sum_j m_j [-range_force + soft factors]`` at every node, as in ``_build``.

*Path constraints* at node ``j`` (on ``s_j`` only), in this order:

1. keep-out: ``||p - s_team||^2 / r_team^2 >= 1`` for the UAVs in ``keep_uavs``;
2. separation: ``||p_a - p_b||^2 / d_min^2 >= 1`` for the pairs in ``sep_pairs``;
3. hard circles (``n_circles``): ``||p - c||^2 / (r_c + e_j)^2 >= 1``, every UAV and circle;
4. no-fly pieces (``n_nofly`` convex pieces of up to ``nofly_edges`` edges): the smooth
   lower bound of ``max_e (n_e . p - o_e)`` ``- e_j >= margin``;
5. operating area (``n_area`` convex pieces of up to ``area_edges`` edges, inside their
   union): one piece gives the linear constraints ``n_e . p - o_e + margin + e_j <= 0``;
   several give a smooth upper bound of ``min_piece max_e (n_e . p - o_e) <= -margin - e_j``.

(:mod:`planner.steering.nlp_geometry`: the smooth forms, the pieces, the padding.)

Every path row enters as ``(row - bound) / inequality_scale`` (:attr:`StagewiseNLP.row_scale`).
``e_j = v T max(m_j, m_{j+1}) / 2`` inflates the geometry of families 3-5 at node ``j`` by
half the longer of its two arcs: signed distances are 1-Lipschitz, so a path of length
``m v T`` between two nodes that both clear by ``e`` clears everywhere (no corner cutting).
The smooth forms are conservative: the smooth constraint satisfied implies the exact one.

Geometry (circles, pieces, margins, the smoothing length) is a parameter; pieces are padded
to the counts of the structure with inert ones (:class:`Geometry`), so a new scenario
geometry never rebuilds. Zero pieces of a family add no constraint and no cost.

Row order (what fatrop's detector needs): ``dyn_0, dyn_1, path_1, dyn_2, path_2, ...,
dyn_{H-1}, path_{H-1}, path_H``; variable order ``u_0, s_1, u_1, s_2, ..., u_{H-1}, s_H``.
fatrop reports ``N = H``, ``nx = [U, 3U+3N, ...]``, ``nu = [0, U, ..., U, 0]`` (``u_0``
plays the free initial state of its first stage).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from .._kernel import BufferedFunction
from .horizon_nlp import DEFAULT_IPOPT, KM, _clearances, _constrained, _inflation, _team_rows
from .stagewise_jit import CompiledCallbacks
from .nlp_geometry import geometry_rows
from .nlp_parameters import Rows, mask_nodes, parameter_symbols
from .row_weights import weighted_nlp
from .stagewise_bounds import tightened, violation_of
from .stagewise_dynamics import StageDynamics, stagewise_objective

log = logging.getLogger(__name__)

SOLVERS = ("fatrop", "ipopt")

# IPOPT's options where it solves the stage-wise form (tests and experiments only): those of the
# lifted form plus the adaptive barrier update.
STAGEWISE_IPOPT = {**DEFAULT_IPOPT, "mu_strategy": "adaptive"}

# fatrop on the stage-wise NLP (its own defaults: tol 1e-8, constr_viol_tol 1e-4, mu_init 0.1,
# bound_push 1e-2, lam_max 1e3). Measured while tuning, on replayed warm starts along fig1a /
# fig1e runs (benchmarks/bench_horizon.py reports the iterations of these settings): a small initial barrier keeps a warm start where it
# is (mu_init 1e-2 -> 1e-5: 12 -> 4 iterations on the approach, 36 -> 12 on the circles);
# zero initial equality multipliers (lam_max ~ 0: fatrop's least-squares estimate is reset)
# beat the least-squares estimate on the circles (-30 % iterations, +0..1 on the approach);
# constr_viol_tol 1e-4 (fatrop's default; 1e-6 before): the dynamics rows' residual (km) is
# removed by the polish (states re-rolled from the controls), and an active inequality's weight
# (its multiplier, row_weights.py) divides its residual; what a returned point must meet is the
# acceptance check (FEASIBILITY_TOL on the true bounds, after the polish). fig1a 600 steps:
# 3.88 -> 3.03 iterations per warm approach call, no fallbacks; 3000 steps: 5 fallbacks as with 1e-6.
# Previous multipliers enter as row weights (row_weights.py). With them, fig1a 3000 steps (total
# iterations; these: 23 099): mu_init 1e-6 43 360, 1e-4 32 524, lam_max 1e3 47 780, bound_push
# 1e-2 24 533. tiny_step_tol (replayed calls): <= 1e-4 the same iterations, 1e-3+ 1.6-2.3x.
# fatrop has no wall-time limit: max_iter bounds a call (about 1 ms per iteration with JIT).
STAGEWISE_FATROP = {
    "tol": 1e-4,
    "tol_acceptable": 1e-3,
    "acceptable_iter": 3,
    "constr_viol_tol": 1e-4,
    "mu_init": 1e-5,
    "bound_push": 1e-4,
    "bound_frac": 1e-4,
    "lam_max": 1e-8,
    "max_iter": 50,
    "print_level": 0,
}

# Path constraints enter the NLP as (row - bound) / INEQUALITY_SCALE: fatrop starts every bound
# multiplier at 1 (it takes no dual warm start), which is then a small multiplier of the row.
INEQUALITY_SCALE = 100.0
# Inequalities are tightened by this much (scaled rows) for the solver, so that a point within
# 1e-6 of the bounds it was given meets the true ones (with room for the polish).
BACKOFF = 2e-6

# fatrop's IpSolverReturnFlag, in its order (stats()["fatrop"]["return_flag"]).
FATROP_STATUS = {0: "Success", 1: "MaxIterExceeded", 2: "StopAtAcceptablePoint", 3: "LocalInfeasibility",
                 4: "LineSearchFailed", 5: "ErrorInStepComputation", 6: "Unknown"}
ACCEPTED = {"Solve_Succeeded", "Solved_To_Acceptable_Level", "Success", "StopAtAcceptablePoint"}
# Statuses of a solve that stopped early; its point is used if feasible (accept_suboptimal).
SUBOPTIMAL = {"MaxIterExceeded", "LineSearchFailed", "Maximum_Iterations_Exceeded", "Maximum_WallTime_Exceeded",
              "Restoration_Failed", "Search_Direction_Becomes_Too_Small"}
# Largest violation accepted in a returned point (after polishing), in the units of _build's rows.
FEASIBILITY_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class StagewiseNLP(CompiledCallbacks):
    """A built stage-wise horizon NLP: solvers, evaluation functions, sizes and index maps.

    Attributes
    ----------
    nlp : dict
        ``{"x", "p", "f", "g"}`` SX expressions (``f`` is the negated objective).
    objective : casadi.Function
        ``(x, p) -> objective`` to maximise.
    constraints : casadi.Function
        ``(x, p) -> g``.
    evaluate : casadi.Function
        ``(x, p) -> (objective, g)``.
    rollout : casadi.Function
        ``(controls (U, H), p) -> x``: the states that the controls lead to (exact dynamics),
        used to build warm starts and to polish returned points.
    terminal_information : casadi.Function
        ``(x, p) -> (3N,)``: each team's normalised information at the end of the plan
        (the argument of its log det).
    lbg, ubg : (n_g,) ndarray
        Constraint bounds (all fixed; the turn bounds are on the controls, see :meth:`bounds`).
    row_scale : (n_g,) ndarray
        What a row of ``g`` was divided by (``inequality_scale`` for the path constraints,
        1 for the dynamics): ``row_scale * (g - bound)`` is in the units of ``_build``'s rows.
    equality : list of bool
        Which rows are equalities (the dynamics), as fatrop's detector needs.
    n_uavs, n_teams, horizon, n_state : int
        ``U``, ``N``, ``H`` and the state size ``3U + 3N``.
    control_index, state_index : (H, U) and (H, 3U+3N) int ndarrays
        Positions of ``u_k`` and ``s_{k+1}`` in ``x``.
    smooth_rows : ndarray of int
        Rows of the no-fly zones, the operating area and the hard circles (nodes and escape
        circles): conservative smooth forms, the only rows :func:`~planner.steering.stagewise_bounds.relaxed_bounds` moves.
    dyn_rows, path_rows : list of ndarray
        Rows of ``g`` of the dynamics ``s_{k+1} - F_k`` (k = 0..H-1) and of the path
        constraints at node ``j`` (j = 1..H).
    structure : dict
        The structure key (team sensors, blocks, counts).
    jit_requested : {False, True, "auto"}
        The planner's ``jit`` (:mod:`planner.steering.jit`): compiled callbacks asked for, and how.
    jit_pending : dict
        Solver name -> path of the library a background build (``jit="auto"``) is making;
        :meth:`solver` switches to it once it is there.
    jit_libraries : dict
        Solver name -> path of its compiled callbacks, or None where compiling was not
        possible (CasADi's virtual machine is used).
    detected : dict or None
        What fatrop's structure detection reported (``N``, ``nx``, ``nu``, ``ng``), after the
        first fatrop solve of a planner.
    memo : dict
        Bounds computed once per call signature (:meth:`bounds`, :meth:`solver_bounds`) and
        the buffered kernels of the functions called every solve (one per thread).
    build_time : float, s
    """

    nlp: dict
    objective: ca.Function
    constraints: ca.Function
    evaluate: ca.Function
    rollout: ca.Function
    terminal_information: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    row_scale: np.ndarray
    equality: list
    n_uavs: int
    n_teams: int
    horizon: int
    n_state: int
    control_index: np.ndarray
    state_index: np.ndarray
    dyn_rows: list
    path_rows: list
    smooth_rows: np.ndarray
    structure: dict
    jit_requested: bool | str
    build_time: float
    solvers: dict = field(default_factory=dict)
    jit_libraries: dict = field(default_factory=dict)
    jit_pending: dict = field(default_factory=dict)
    detected: dict | None = None
    memo: dict = field(default_factory=dict, repr=False)

    @property
    def n_x(self) -> int:
        return int(self.nlp["x"].numel())

    @property
    def n_g(self) -> int:
        return int(self.nlp["g"].numel())

    def jit_used(self, name: str) -> bool:
        """Whether solver ``name`` calls compiled callbacks (False before it is created)."""
        return self.jit_libraries.get(name) is not None

    def bounds(self, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
        """``(lbx, ubx)``: the turn bounds ``|u_k| <= m_{k+1} max_turn``; states are free.

        Computed once per ``max_turn`` and kept (read-only arrays).
        """
        key = ("bounds", float(max_turn))
        if key not in self.memo:
            self.memo[key] = _read_only(*self._bounds(max_turn))
        return self.memo[key]

    def _bounds(self, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
        lbx = np.full(self.n_x, -np.inf)
        ubx = np.full(self.n_x, np.inf)
        c = self.structure["control_scale"]
        for k, m in enumerate(self.structure["blocks"]):
            lbx[self.control_index[k]] = -m * max_turn / c
            ubx[self.control_index[k]] = m * max_turn / c
        return lbx, ubx

    def solver(self, name: str, options: dict | None = None) -> ca.Function:
        """The ``"fatrop"`` or ``"ipopt"`` solver of this NLP (created on first use, then cached).

        ``options`` override :data:`STAGEWISE_FATROP` / :data:`STAGEWISE_IPOPT`; each distinct
        set of options is its own cached solver. fatrop solves the rows weighted
        (:func:`~planner.steering.row_weights.weighted_nlp`): its ``p`` is this NLP's ``p``
        followed by ``n_g`` row weights, the reference turns and the proximal weights (one
        each per control).
        """
        key, _ = self._solver_key(name, options)
        self._switch_when_built(name)
        solver = self.solvers.get(key)
        if solver is None:
            t0 = time.perf_counter()
            source, opts = self._solver_inputs(name, options)
            library = self._library(name, source, opts) if self.jit_requested else None
            solver = self._on_library(name, library, opts) if library is not None else None
            if solver is None:
                solver = ca.nlpsol(f"horizon_stagewise_{name}", name, source, opts)
            self.solvers[key] = solver
            log.info("created %s solver on the stage-wise NLP in %.2f s", name, time.perf_counter() - t0)
        return solver

    def _solver_key(self, name: str, options: dict | None) -> tuple[tuple, dict]:
        """``(cache key, merged solver options)`` of solver ``name`` with ``options`` (see :meth:`solver`): cheap, every solve asks."""
        if name not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {name!r}")
        merged = dict(STAGEWISE_FATROP if name == "fatrop" else STAGEWISE_IPOPT)
        merged.update(options or {})
        return (name, tuple(sorted(merged.items()))), merged

    def _solver_inputs(self, name: str, options: dict | None) -> tuple[dict, dict]:
        """``(NLP, nlpsol options)`` of solver ``name`` with ``options``: the NLP built here (the weighted one for fatrop), only where a solver is made."""
        _, merged = self._solver_key(name, options)
        opts = {"print_time": False, "error_on_fail": False, "equality": self.equality}
        if name == "fatrop":
            opts.update({"structure_detection": "auto", "fatrop": merged, "expand": True})
        else:
            opts.update({"ipopt": merged})
        source = weighted_nlp(self.nlp, self.control_index) if name == "fatrop" else self.nlp
        return source, opts

    def solver_kernel(self, name: str, options: dict | None = None) -> BufferedFunction:
        """Solver ``name`` (:meth:`solver`) called through buffers, one kernel per thread.

        ``kernel(x0, p, lbx, ubx, lbg, ubg) -> (x, f, g, lam_x, lam_g, lam_p)``, the same numbers
        as ``solver(x0=x0, p=p, ...)``, evaluated in preallocated buffers instead of through
        CasADi matrices (measured on fig1a, H = 20: about 0.6 ms less per warm call). The
        kernel solves in its own memory of the solver: its statistics are ``kernel.stats()``
        (:meth:`solver_stats`), not ``solver(...).stats()``.
        """
        solver = self.solver(name, options)
        return self._kernel(("solver", id(solver)), solver)

    def solver_stats(self, name: str, options: dict | None = None) -> dict:
        """Statistics of the last solve by solver ``name`` in this thread: through :meth:`solver_kernel` if it solved, else a plain call's."""
        solver = self.solver(name, options)
        kernel = self.memo.get(("kernel", ("solver", id(solver)), threading.get_ident()))
        return solver.stats() if kernel is None else kernel.stats()

    def objective_value(self, x, p, solver: str | None = None) -> float:
        """The objective at ``x``, through solver ``solver``'s compiled ``nlp_f`` where JIT is in use."""
        external = self._external(solver, "nlp_f")
        if external is not None:
            return -float(external(x, self.solver_parameters(p) if solver == "fatrop" else p)[0].item())
        return float(self._kernel("objective", self.objective)(x, p)[0].item())

    def objective_and_rows(self, x, p, solver: str | None = None) -> tuple[float, np.ndarray]:
        """``(objective, g)`` at ``x`` (the rows unweighted), through solver ``solver``'s compiled ``nlp_f`` and ``nlp_g`` where JIT is in use."""
        f, g = self._external(solver, "nlp_f"), self._external(solver, "nlp_g")
        if f is not None and g is not None:
            ps = self.solver_parameters(p) if solver == "fatrop" else p
            return -float(f(x, ps)[0].item()), g(x, ps)[0]
        objective, rows = self._kernel("evaluate", self.evaluate)(x, p)
        return float(np.asarray(objective).item()), np.asarray(rows).ravel()

    def _external(self, solver: str | None, name: str) -> BufferedFunction | None:
        """Callback ``name`` of solver ``solver``'s compiled library, through buffers (None without JIT)."""
        lib = self.jit_libraries.get(solver) if solver is not None else None
        if lib is None:
            return None
        f = self.solvers.get(("external", lib, name))
        if f is None:
            f = self.solvers[("external", lib, name)] = ca.external(name, lib)
        return self._kernel(("external", lib, name), f)

    def solver_parameters(self, p, weights=None, u_start=None, rho=None) -> np.ndarray:
        """``p`` as fatrop's NLP (:func:`~planner.steering.row_weights.weighted_nlp`) takes it: then the row weights, the reference turns and the proximal weights.

        Defaults: unit weights and no proximal term, at which its ``f`` and ``g`` are this NLP's.
        """
        n = self.control_index.size
        return np.concatenate([p, np.ones(self.n_g) if weights is None else weights, np.zeros(n) if u_start is None else u_start,
                               np.zeros(n) if rho is None else rho])

    def _kernel(self, name, function: ca.Function) -> BufferedFunction:
        """``function`` called through buffers (:class:`~planner._kernel.BufferedFunction`), one per thread."""
        key = ("kernel", name, threading.get_ident())
        kernel = self.memo.get(key)
        if kernel is None:
            kernel = self.memo[key] = BufferedFunction(function)
        return kernel

    def roll(self, controls, p) -> np.ndarray:
        """``x`` (n_x,) of ``controls`` (U, H) through :attr:`rollout` (the exact dynamics)."""
        return self._kernel("rollout", self.rollout)(controls, p)[0]

    def controls_of(self, x) -> np.ndarray:
        """``(H, U)`` heading changes of ``x`` (rad)."""
        return np.asarray(x, dtype=float).ravel()[self.control_index] * self.structure["control_scale"]

    def states_of(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node headings ``(H, U)`` (rad), positions ``(H, U, 2)`` (m) and information ``(H, N, 3)`` of ``x``."""
        s = np.asarray(x, dtype=float).ravel()[self.state_index]
        U = self.n_uavs
        pos = np.stack([s[:, :U], s[:, U : 2 * U]], axis=2) * KM
        return s[:, 2 * U : 3 * U], pos, s[:, 3 * U :].reshape(self.horizon, self.n_teams, 3)

    def from_nodes(self, headings0, node_psi, p) -> np.ndarray:
        """``x`` of node headings ``(H, U)`` flown from the current headings (exact dynamics)."""
        controls = np.diff(np.concatenate([np.asarray(headings0, dtype=float)[None], node_psi]), axis=0)
        return self.roll(controls.T, p)

    def polish(self, x, p) -> np.ndarray:
        """``x`` with its states recomputed from its controls: the dynamics hold to round-off."""
        return self.roll(self.controls_of(x).T, p)

    def solver_bounds(self, backoff: float) -> tuple[np.ndarray, np.ndarray]:
        """``(lbg, ubg)`` with every inequality tightened by ``backoff`` (scaled rows).

        A solver stops with ``g`` within its ``constr_viol_tol`` of the bounds it was given;
        with ``backoff >= constr_viol_tol`` the returned point meets the true bounds. Computed
        once per ``backoff`` and kept (read-only arrays).
        """
        key = ("solver_bounds", float(backoff))
        if key not in self.memo:
            self.memo[key] = _read_only(*tightened(self.lbg, self.ubg, self.equality, backoff))
        return self.memo[key]

    def violation(self, x, p, lbx=None, ubx=None, bounds=None) -> float:
        """Largest violation of the true bounds (or of ``bounds``, ``(lbg, ubg)``) at ``x``, in the units of ``_build``'s rows."""
        return violation_of(self._kernel("constraints", self.constraints)(x, p)[0], self, x, lbx, ubx, bounds)


@lru_cache(maxsize=32)
def build_stagewise(
    team_sensors: tuple,
    blocks: tuple,
    n_threats: int,
    *,
    keep_uavs: tuple | None = None,
    sep_pairs: tuple | None = None,
    escape_pairs: tuple | None = None,
    n_circles: int = 0,
    n_nofly: int = 0,
    nofly_edges: int = 0,
    n_area: int = 0,
    area_edges: int = 0,
    nofly_smoothing: str = "softmax",
    jit: bool = False,
    inequality_scale: float = INEQUALITY_SCALE,
    control_scale: float = 1.0,
    criterion: str = "sum",
) -> StagewiseNLP:
    """Build (once per structure) the stage-wise horizon NLP.

    Parameters
    ----------
    team_sensors : tuple of tuple of str
        Each team's sensor kinds, teams in order; a team's kinds all
        :data:`~planner.steering.nlp_parameters.MASKED`: its kinds at each node are parameters.
    blocks : tuple of int
        Steps per node (``H`` entries).
    n_threats : int
        Threats of the soft factors.
    keep_uavs : tuple of int, optional
        UAVs whose keep-out circle is a constraint (default all).
    sep_pairs : tuple of (int, int), optional
        UAV pairs kept ``min_separation`` apart at every node (default all).
    escape_pairs : tuple of (int, int), optional
        Pairs whose node-1 escape circles keep the lockstep bounds (default ``sep_pairs``;
        none where the safety layer does not check separation).
    n_circles, n_nofly, nofly_edges, n_area, area_edges : int
        Padded counts of the extra geometry (:class:`~planner.steering.nlp_geometry.Geometry`);
        0 adds nothing.
    nofly_smoothing : {"softmax", "lse"}
        Smooth lower bound of the no-fly max: :func:`smooth_max_lower`, or
        ``logsumexp - tau log E``.
    jit : {False, True, "auto"}
        Compile the callbacks (cached on disk, :func:`jit_cache_dir`); ``"auto"``: use them
        where compiled, else compile them in the background and switch once they are
        (:mod:`planner.steering.jit`); falls back to the virtual machine where no compiler
        works (see :meth:`StagewiseNLP.jit_used`).
    criterion : {"sum", "steps"}
        The information term (:func:`~planner.steering.stagewise_dynamics.stagewise_objective`).
    Returns
    -------
    StagewiseNLP

    Notes
    -----
    The parameter vector is that of :meth:`RecedingHorizonPlanner._parameters` followed by
    :meth:`~planner.steering.nlp_geometry.Geometry.parameters` (the layout of
    :func:`~planner.steering.nlp_parameters.parameter_symbols`, the lifted form's too).
    """
    t0 = time.perf_counter()
    if nofly_smoothing not in ("softmax", "lse"):
        raise ValueError(f"nofly_smoothing must be 'softmax' or 'lse', got {nofly_smoothing!r}")
    sizes = [len(s) for s in team_sensors]
    U, N, H = sum(sizes), len(sizes), len(blocks)
    NS = 3 * U + 3 * N
    keep_uavs, sep_pairs, escape_pairs = _constrained(U, keep_uavs, sep_pairs, escape_pairs)
    counts = {"n_circles": n_circles, "n_nofly": n_nofly, "nofly_edges": nofly_edges, "n_area": n_area, "area_edges": area_edges}
    sym = parameter_symbols(U, N, n_threats, counts, mask_nodes(team_sensors, H))
    p = sym.vector()
    S = sym.S_m / KM
    rows, team_of = _team_rows(sizes)
    inflation = _inflation(sym.step, blocks)  # node j+1 (0-based j)

    u = [ca.SX.sym(f"turn_{k}", U) for k in range(H)]
    s = [ca.SX.sym(f"state_{j + 1}", NS) for j in range(H)]
    dynamics = StageDynamics(sym, team_sensors, blocks, rows, U)
    state0 = dynamics.state0()

    rows_of = _PathRows(sym, dynamics, S, team_of, keep_uavs, sep_pairs, escape_pairs, inflation, counts, nofly_smoothing)
    collected, dyn_rows, path_rows, smooth_rows = rows_of.collect(state0, u, s, inequality_scale, control_scale)
    objective, finals = stagewise_objective(sym, dynamics, s, S, blocks, rows, U, N, criterion)

    x = ca.vertcat(*[ca.vertcat(u[k], s[k]) for k in range(H)])
    g = ca.vertcat(*collected.g)
    nlp = {"x": x, "p": p, "f": -objective, "g": g}
    per = U + NS
    control_index = np.array([[k * per + a for a in range(U)] for k in range(H)])
    state_index = np.array([[k * per + U + a for a in range(NS)] for k in range(H)])
    rollout = _rollout(dynamics, state0, p, U, H, control_scale)

    structure = {"team_sensors": team_sensors, "blocks": tuple(blocks), "n_threats": n_threats, "keep_uavs": keep_uavs,
                 "sep_pairs": sep_pairs, "escape_pairs": escape_pairs, "n_circles": n_circles, "n_nofly": n_nofly,
                 "nofly_edges": nofly_edges, "n_area": n_area, "area_edges": area_edges, "nofly_smoothing": nofly_smoothing,
                 "inequality_scale": inequality_scale, "control_scale": control_scale, "criterion": criterion}
    problem = StagewiseNLP(
        nlp=nlp,
        objective=ca.Function("horizon_stagewise_objective", [x, p], [objective], ["x", "p"], ["objective"]),
        constraints=ca.Function("horizon_stagewise_constraints", [x, p], [g], ["x", "p"], ["g"]),
        evaluate=ca.Function("horizon_stagewise_evaluate", [x, p], [objective, g], ["x", "p"], ["objective", "g"]),
        rollout=rollout,
        terminal_information=ca.Function("horizon_stagewise_terminal_information", [x, p], [ca.vertcat(*finals)], ["x", "p"], ["information"]),
        lbg=np.array(collected.lbg, dtype=float),
        ubg=np.array(collected.ubg, dtype=float),
        row_scale=np.array(collected.row_scale),
        equality=collected.equality,
        n_uavs=U,
        n_teams=N,
        horizon=H,
        n_state=NS,
        control_index=control_index,
        state_index=state_index,
        dyn_rows=dyn_rows,
        path_rows=path_rows,
        smooth_rows=smooth_rows,
        structure=structure,
        jit_requested=jit if jit == "auto" else bool(jit),
        build_time=0.0,
    )
    object.__setattr__(problem, "build_time", time.perf_counter() - t0)
    log.info("built stage-wise horizon NLP (U=%d, H=%d, %d variables, %d constraints) in %.2f s",
             U, H, problem.n_x, problem.n_g, problem.build_time)
    return problem


class _PathRows:
    """The stage-wise NLP's constraint rows: each node's dynamics, then the path constraints of the node it reaches."""

    def __init__(self, sym, dynamics, S, team_of, keep_uavs, sep_pairs, escape_pairs, inflation, counts, nofly_smoothing):
        self.sym, self.dynamics, self.S, self.team_of = sym, dynamics, S, team_of
        self.keep_uavs, self.sep_pairs, self.escape_pairs = keep_uavs, sep_pairs, escape_pairs
        self.inflation, self.counts, self.nofly_smoothing = inflation, counts, nofly_smoothing

    def path(self, j, state) -> list:
        """Path constraints at node j + 1 (0-based j): list of (expr, lo, hi, smooth); ``smooth``: a conservative smooth row of the geometry."""
        sym, S, c = self.sym, self.S, self.counts
        X, Y, PSI, _ = self.dynamics.split(state)
        out = [(block, 1.0, np.inf, False) for block in _clearances(X, Y, S, sym.radii, self.team_of, self.keep_uavs, self.sep_pairs, sym.min_sep)]
        out.extend((*row, True) for row in geometry_rows(X, Y, self.inflation[j], sym.geometry, c, self.nofly_smoothing))
        if j == 0:  # node 1 keeps its escape circles: the executed step is certifiable
            escape = sym.escape_rows(X, Y, PSI, S, self.team_of, self.keep_uavs, self.escape_pairs, c)
            n_geometry = bool(c["n_circles"]) + bool(c["n_nofly"] and c["nofly_edges"]) + bool(c["n_area"] and c["area_edges"])  # its last rows
            out.extend((*row, i >= len(escape) - n_geometry) for i, row in enumerate(escape))
        return out

    def collect(self, state0, u, s, inequality_scale: float, control_scale: float) -> tuple:
        """``(rows, dyn_rows, path_rows)``: the rows of controls ``u`` and node states ``s``, and each node's row indices."""
        collected = Rows(inequality_scale)
        dyn_rows, path_rows, smooth = [], [], []
        H = len(s)
        for k in range(H):
            prev = state0 if k == 0 else self.dynamics.split(s[k - 1])
            dyn_rows.append(collected.add(s[k] - self.dynamics(k, prev, control_scale * u[k]), 0.0, 0.0, True))
            if k >= 1:
                path_rows.append(self._add_path(collected, k - 1, s[k - 1], smooth))
        path_rows.append(self._add_path(collected, H - 1, s[H - 1], smooth))
        return collected, dyn_rows, path_rows, np.array(smooth, dtype=int)

    def _add_path(self, collected, j, state, smooth: list) -> np.ndarray:
        """Add node j + 1's path rows to ``collected``; their indices (those of smooth rows appended to ``smooth``)."""
        idx = []
        for e, lo, hi, is_smooth in self.path(j, state):
            idx.append(collected.add(e, lo, hi, False))
            if is_smooth:
                smooth.extend(idx[-1].tolist())
        return np.concatenate(idx) if idx else np.zeros(0, dtype=int)


def _rollout(dynamics, state0, p, U: int, H: int, control_scale: float) -> ca.Function:
    """Rollout: the states that given controls lead to (same dynamics, evaluated forward)."""
    ctrl = ca.SX.sym("controls", U, H)
    xs, prev = [], state0
    for k in range(H):
        nxt = dynamics(k, prev, ctrl[:, k])
        xs += [ctrl[:, k] / control_scale, nxt]
        prev = dynamics.split(nxt)
    return ca.Function("horizon_stagewise_rollout", [ctrl, p], [ca.vertcat(*xs)], ["controls", "p"], ["x"])


def _read_only(*arrays) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.setflags(write=False)
    return arrays
