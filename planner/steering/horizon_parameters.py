"""The receding-horizon NLP's parameter vector, the same for both of its forms.

:class:`HorizonParameters` puts together, for one planning call, what the NLP's parameters
hold (see :func:`~planner.steering.nlp_parameters.parameter_symbols` for their layout): the
state, the information gathered and planned, the objective's weights, the limits, the
geometry, and last the node-1 escape radii and loiter sides. The last ``2 U`` entries are
filled in separately (:meth:`HorizonParameters.with_sides`): the start of a solve does not
depend on them, so the sides are chosen once that start is known.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from models._checks import COMPILED_CACHE_SIZE
from models.fim import build_fim

from .._kernel import BufferedFunction
from .horizon_nlp import KM
from .safety import BUFFER, LEFT, RIGHT, pair_bounds, turn_centres


class HorizonParameters:
    """The parameter vector of one planner's NLP.

    Parameters
    ----------
    layout : Layout
        The planner's arrays (:func:`~planner.scenario.layout.layout_of`).
    myopic : MyopicPlanner
        The planner's myopic planner: its safety layer (turn circles, sides) and keep-out
        margin.
    geometry_p : ndarray
        The geometry's parameters (:meth:`~planner.steering.nlp_geometry.NLPGeometry.parameters`).
    """

    def __init__(self, layout, myopic, geometry_p):
        self.layout = layout
        self.myopic = myopic
        self.geometry_p = geometry_p
        self._fim_kernels = OrderedDict()  # team sensors -> buffered build_fim

    def fim(self, sensors) -> BufferedFunction:
        """The compiled hybrid FIM of one team's sensors, called through buffers (this planner's own)."""
        kernel = self._fim_kernels.get(sensors)
        if kernel is None:
            kernel = self._fim_kernels[sensors] = BufferedFunction(build_fim(tuple(sensors)))
            while len(self._fim_kernels) > COMPILED_CACHE_SIZE:
                self._fim_kernels.popitem(last=False)
        return kernel

    def _information(self, P, S, priors, team_sensors, span, terminal) -> tuple[np.ndarray, np.ndarray]:
        """Per team, the lifted information's scale and the weight of the range force and soft factors."""
        lay = self.layout
        # Normalise each team's information by its prior's scale (or one step's, with no
        # prior) so the lifted entries are O(1); log det only shifts by a constant.
        planned = np.array(
            [(span + terminal) * np.trace(self.fim(team_sensors[i])(P[sl], S[i], lay.noise_vector)[0]) for i, sl in enumerate(lay.slices)]
        )
        gathered = np.array([np.trace(prior) for prior in priors])
        scales = np.where(gathered > 0, gathered, np.maximum(planned, 1e-300))
        # The gradient of log det(prior + planned) shrinks like planned / (prior + planned)
        # as information accumulates; the range force and soft factors are weighted by the
        # same share, so they keep the balance they have in the paper's one-step objective.
        weights = planned / np.maximum(planned + gathered, 1e-300)
        return scales, weights

    def base(self, P, headings, S, priors, team_sensors, span, terminal, min_separation, masks=None) -> tuple[np.ndarray, np.ndarray]:
        """The parameter vector with the escape radii and sides left zero, and the loiter clearances ``now`` they take.

        ``span``: the planned steps; ``terminal``: the measurements counted at the final node;
        ``min_separation``: the planner's, m; ``masks``: the ``sensor_masks`` (U, 3 M) of an
        NLP with masked teams (:func:`~planner.steering.horizon_forms.planned_masks`), None without.
        """
        lay = self.layout
        scales, weights = self._information(P, S, priors, team_sensors, span, terminal)
        prior_block = np.concatenate(list(priors), axis=1)
        safety = self.myopic.safety
        centres, offsets = turn_centres(P, headings, safety.R, safety.phi)
        now = self.loiter_clearances(centres, S)
        keep_out = self.keep_out_radii(now)
        # The separation kept by the NLP: the scenario's plus the safety layer's first buffer
        # and a metre for the solver's tolerance, so a converged plan certifies (less where
        # a pair's loiter circles keep less now: :meth:`with_sides`).
        separation = min_separation + 2.0 * BUFFER if min_separation > 0 else 1e-3
        self._loiter, self._separations = (centres, offsets), (min_separation, separation)  # for with_sides
        parts = [
            P / KM,
            headings,
            S,
            prior_block,
            scales,
            weights,
            np.array([terminal]),
            lay.noise_vector,
            lay.betas,
            lay.threat_centers / KM,
            lay.threat_kappas / KM,
            np.array([lay.clearance / KM]),
            keep_out / KM,
            np.array([separation / KM]),
            np.array([lay.step_length / KM]),
            np.array([lay.max_turn]),
        ]
        self._separation_at = sum(np.asarray(q).size for q in parts[:-3])
        base = np.concatenate([np.asarray(q, dtype=float).ravel(order="F") for q in parts])
        masks = np.zeros(0) if masks is None else np.asarray(masks, dtype=float).ravel(order="F")
        return np.concatenate([base, self.geometry_p, masks, np.zeros(2 * lay.n_uavs)]), now

    def with_sides(self, base, now, sides) -> np.ndarray:
        """``base`` (from :meth:`base`) with the escape radii of ``sides`` and the sides themselves."""
        U = self.layout.n_uavs
        p = base.copy()
        p[-2 * U : -U] = self.escape_radius(now, sides) / KM
        p[-U:] = sides
        p[self._separation_at] = self.separation_kept(sides) / KM
        return p

    def separation_kept(self, sides) -> float:
        """m: the separation the NLP's pair rows keep, with node 1's escape circles on ``sides``.

        The scenario's plus two buffers (:meth:`base`), but no more than the closest pair's
        lockstep bound of the current loiter circles on those sides less half a buffer, and
        no less than the scenario's: a state the safety layer accepts within the buffers
        (two UAVs loitering 101 m apart where the NLP asked 102) keeps a solution, loitering,
        as the keep-out rows do (:meth:`loiter_clearances`).
        """
        min_separation, separation = self._separations
        U = self.layout.n_uavs
        if min_separation <= 0 or U < 2:
            return separation
        centres, offsets = self._loiter
        u, v = np.triu_indices(U, 1)
        side = np.where(np.asarray(sides) > 0, LEFT, RIGHT)
        bounds = pair_bounds(centres[u], offsets[u], centres[v], offsets[v], self.myopic.safety.R)[np.arange(u.size), side[u], side[v]]
        return float(np.clip(bounds.min() - 0.5 * BUFFER, min_separation, separation))

    def loiter_clearances(self, centres, S) -> np.ndarray:
        """(U, 2) m: how far each UAV's left and right loiter circles now keep from its team's estimate (less half a buffer).

        What the keep-out rows may ask (:meth:`keep_out_radii`, :meth:`escape_radius`): nodes
        keep the team's keep-out radius plus the planners' margin; the node-1 escape circle
        (see :func:`~planner.steering.nlp_geometry.escape_rows`) the radius plus the buffer
        (the safety layer's exact tier). Where the UAV's current loiter circles are already
        closer (the estimate moved), neither asks more than they keep (the escape circle: the
        one on its side; the nodes: the farther one), so that loitering meets the rows and the
        NLP has a solution. ``centres``: the UAVs' loiter-circle centres (:func:`turn_centres`).
        """
        return np.linalg.norm(centres - S[self.layout.team_of_uav][:, None], axis=-1) - self.myopic.safety.R - 0.5 * BUFFER

    def keep_out_radii(self, now) -> np.ndarray:
        """Per UAV, m: the keep-out radius its nodes keep (``now`` from :meth:`loiter_clearances`)."""
        lay = self.layout
        return np.minimum(lay.hard_radii[lay.team_of_uav] + self.myopic.keep_out_margin, now.max(axis=1))

    def escape_radius(self, now, sides) -> np.ndarray:
        """Per UAV, m: the keep-out radius its node-1 escape circle on side ``sides`` clears."""
        lay = self.layout
        mine = now[np.arange(lay.n_uavs), np.where(np.asarray(sides) > 0, LEFT, RIGHT)]
        return np.minimum(lay.hard_radii[lay.team_of_uav] + BUFFER, mine)
