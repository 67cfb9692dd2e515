"""What both forms of the receding-horizon NLP share: the parameter symbols' layout, the row collector.

Both builders (the lifted NLP of :mod:`planner.steering.horizon_nlp` and the stage-wise NLP
of :mod:`planner.steering.stagewise_nlp`) take the same parameter vector, the one
:class:`~planner.steering.horizon_parameters.HorizonParameters` fills in. Its layout, in order
(each block column-major, lengths in km):

=====================  ==========  ===============================================
block                  shape       what
=====================  ==========  ===============================================
``uav_positions_km``   (U, 2)      current positions
``uav_headings``       (U,)        current headings, rad
``emitter_estimates``  (N, 2)      estimates, m (the FIM differentiates in metres)
``fim_priors``         (2, 2N)     information gathered, teams side by side
``fim_scales``         (N,)        normalisation of the lifted information
``shaping_weights``    (N,)        weights of the range force and soft factors
``terminal_steps``     ()          measurements counted at the final node
``noise``              (NOISE,)    the noise vector
``betas``              (N,)        range-force exponents
``threat_centers_km``  (T, 2)
``threat_kappas_km``   (T,)
``clearance_km``       ()          collision clearance of the soft factors
``keep_out_radii_km``  (U,)        the keep-out radius each UAV's nodes keep
``min_separation_km``  ()
``step_length_km``     ()
``max_turn``           ()          rad per step
geometry               ...         :func:`~planner.steering.nlp_geometry.geometry_symbols`
``sensor_masks``       (U, 3 M)    per node, each UAV's 0/1 kinds (:data:`MASKED` teams; M = 0 without)
``escape_radii_km``    (U,)        the radius each node-1 escape circle clears
``escape_sides``       (U,)        +1 / -1: the side of each escape circle
=====================  ==========  ===============================================

A team whose kinds are :data:`MASKED` measures, at node ``n`` (0-based; ``n = H`` for the
terminal measurements), the kinds of columns ``3 n .. 3 n + 2`` of ``sensor_masks``
(:func:`models.fim.masked_fim_sx`): its allocation can change from step to step and from node
to node without a new NLP. Other teams' kinds are structure.

:class:`Rows` collects the constraint rows as a builder adds them, with their bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.fim import hybrid_fim_sx, masked_fim_sx
from models.noise import NOISE_SIZE

from .nlp_geometry import escape_rows, geometry_symbols

# The kind of every UAV of a team whose kinds are parameters (``sensor_masks``).
MASKED = "masked"


def is_masked(sensors) -> bool:
    """Whether a team's kinds in an NLP's structure are :data:`MASKED` (parameters)."""
    return len(sensors) > 0 and sensors[0] == MASKED


def mask_nodes(team_sensors, nodes: int) -> int:
    """Mask sets of an NLP of ``nodes`` nodes: one per node and the terminal one where a team is masked, else 0."""
    return nodes + 1 if any(is_masked(k) for k in team_sensors) else 0


@dataclass(frozen=True)
class ParameterSymbols:
    """The NLP's parameter symbols, block by block (see the module's table)."""

    p0: ca.SX
    psi0: ca.SX
    S_m: ca.SX
    priors: ca.SX
    scales: ca.SX
    weights: ca.SX
    tail: ca.SX
    noise: ca.SX
    betas: ca.SX
    centers: ca.SX
    kappas: ca.SX
    rho: ca.SX
    radii: ca.SX
    min_sep: ca.SX
    step: ca.SX
    max_turn: ca.SX
    geometry: list
    masks: ca.SX
    escape_radii: ca.SX
    sides: ca.SX

    def blocks(self) -> list:
        """The symbols in the order of the vector."""
        return [self.p0, self.psi0, self.S_m, self.priors, self.scales, self.weights, self.tail, self.noise, self.betas,
                self.centers, self.kappas, self.rho, self.radii, self.min_sep, self.step, self.max_turn, *self.geometry,
                self.masks, self.escape_radii, self.sides]

    def vector(self) -> ca.SX:
        """The parameter vector ``p`` of the NLP."""
        return ca.vertcat(*[ca.vec(q) for q in self.blocks()])

    def team_fim(self, P_m, i: int, rows, sensors, node: int) -> ca.SX:
        """Team ``i``'s hybrid FIM at positions ``P_m`` (its UAVs', m), of its ``sensors``, or of node ``node``'s masks."""
        if is_masked(sensors):
            return masked_fim_sx(P_m, self.S_m[i, :].T, self.noise, self.masks[rows, 3 * node : 3 * node + 3])
        return hybrid_fim_sx(P_m, self.S_m[i, :].T, self.noise, sensors)

    def escape_rows(self, X, Y, psi, S, team_of, keep_uavs, escape_pairs, counts: dict) -> list:
        """Node 1's escape-circle rows (:func:`~planner.steering.nlp_geometry.escape_rows`) of node-1 states ``X, Y, psi``.

        ``S``: the estimates in km; ``team_of``: each UAV's team.
        """
        U = len(team_of)
        return escape_rows(X, Y, psi, self.sides, self.p0[:, 0], self.p0[:, 1], self.step, self.max_turn, pairs=escape_pairs,
                           min_sep=self.min_sep, keep=keep_uavs, keep_centres=[S[int(team_of[a]), :].T for a in range(U)],
                           keep_radii=[self.escape_radii[a] for a in range(U)], symbols=self.geometry, counts=counts)


def parameter_symbols(n_uavs: int, n_teams: int, n_threats: int, counts: dict, n_masks: int = 0) -> ParameterSymbols:
    """The parameter symbols of an NLP of ``n_uavs`` UAVs in ``n_teams`` teams, ``n_threats`` threats and geometry ``counts``.

    ``n_masks``: the mask sets of ``sensor_masks`` (:func:`mask_nodes`).
    """
    U, N = n_uavs, n_teams
    return ParameterSymbols(
        p0=ca.SX.sym("uav_positions_km", U, 2),
        psi0=ca.SX.sym("uav_headings", U),
        S_m=ca.SX.sym("emitter_estimates", N, 2),  # metres: the FIM differentiates with respect to it
        priors=ca.SX.sym("fim_priors", 2, 2 * N),
        scales=ca.SX.sym("fim_scales", N),
        weights=ca.SX.sym("shaping_weights", N),
        tail=ca.SX.sym("terminal_steps"),
        noise=ca.SX.sym("noise", NOISE_SIZE),
        betas=ca.SX.sym("betas", N),
        centers=ca.SX.sym("threat_centers_km", n_threats, 2),
        kappas=ca.SX.sym("threat_kappas_km", n_threats),
        rho=ca.SX.sym("clearance_km"),
        radii=ca.SX.sym("keep_out_radii_km", U),  # per UAV: its team's keep-out radius, with the margin the plan keeps
        min_sep=ca.SX.sym("min_separation_km"),
        step=ca.SX.sym("step_length_km"),
        max_turn=ca.SX.sym("max_turn"),  # the stage-wise form uses it in the bounds only; kept so the vectors match
        geometry=geometry_symbols(**counts),
        masks=ca.SX.sym("sensor_masks", U, 3 * n_masks),
        escape_radii=ca.SX.sym("escape_radii_km", U),  # per UAV, the keep-out radius its escape circle clears
        sides=ca.SX.sym("escape_sides", U),
    )


class Rows:
    """Constraint rows as a builder adds them: expressions, bounds, which are equalities, and their scales.

    With ``inequality_scale`` other than 1, an inequality enters as ``(row - bound) / scale``
    with its bounds shifted to match (the stage-wise form: a solver's initial bound
    multipliers of 1 are then small multipliers of the original rows); equalities, and every
    row with a scale of 1, enter as they are.
    """

    def __init__(self, inequality_scale: float = 1.0):
        self.inequality_scale = inequality_scale
        self.g, self.lbg, self.ubg, self.equality, self.row_scale = [], [], [], [], []
        self.size = 0

    def add(self, expr, lo, hi, eq: bool = False) -> np.ndarray:
        """Append the rows ``lo <= expr <= hi``; returns their indices."""
        start = self.size
        if not eq and self.inequality_scale != 1.0:
            ref = lo if np.isfinite(lo) else hi
            expr = (expr - ref) / self.inequality_scale
            lo, hi = lo - ref, hi - ref
        self.g.append(expr)
        n = int(expr.numel())
        self.size += n
        self.row_scale.extend([1.0 if eq else self.inequality_scale] * n)
        self.lbg.extend([lo] * n)
        self.ubg.extend([hi] * n)
        self.equality.extend([eq] * n)
        return np.arange(start, start + n)
