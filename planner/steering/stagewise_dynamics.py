"""The stage-wise horizon NLP's dynamics (:mod:`planner.steering.stagewise_nlp`), a node's state from the last, and its objective.

A state is ``(X, Y, PSI, INFO)``: east and north positions (km) and headings of every UAV,
then each team's normalised information entries ``(a, b, c)`` gathered before the node. A
node of ``m`` steps flies an exact arc of ``m`` chords at a constant turn rate.
"""

from __future__ import annotations

import casadi as ca

from models.objective import range_force_sx, soft_factors_sx

from .horizon_nlp import KM
from .nlp_parameters import is_masked


class StageDynamics:
    """The stage-wise NLP's dynamics (the state and the arcs of the module's docstring) for one structure."""

    def __init__(self, sym, team_sensors, blocks, rows, U: int):
        self.sym, self.team_sensors, self.blocks, self.rows, self.U = sym, team_sensors, blocks, rows, U
        self.N = len(team_sensors)

    def split(self, state):
        U = self.U
        return state[:U], state[U : 2 * U], state[2 * U : 3 * U], state[3 * U :]

    def fim_entries(self, X, Y, i, node: int):
        """Team ``i``'s normalised FIM entries at positions ``X, Y`` (km), measured at node ``node`` (0-based; ``H``: terminal).

        The node picks a masked team's kinds (:meth:`ParameterSymbols.team_fim`).
        """
        sym = self.sym
        P_m = KM * ca.horzcat(X, Y)[self.rows[i], :]
        F = sym.team_fim(P_m, i, self.rows[i], self.team_sensors[i], node)
        return ca.vertcat(F[0, 0], F[0, 1], F[1, 1]) / sym.scales[i]

    def state0(self) -> tuple:
        """The current state, of the parameters: positions, headings and the prior's normalised entries."""
        sym = self.sym
        priors, scales = sym.priors, sym.scales
        prior_entries = ca.vertcat(*[ca.vertcat(priors[0, 2 * i], priors[0, 2 * i + 1], priors[1, 2 * i + 1]) / scales[i] for i in range(self.N)])
        return (sym.p0[:, 0], sym.p0[:, 1], sym.psi0, prior_entries)

    def __call__(self, k, prev, uk):
        """The state after node ``k`` (0-based) of ``prev`` and the node's turn ``uk``: an exact arc of m chords."""
        X, Y, PSI, INFO = prev
        step = self.sym.step
        m = int(self.blocks[k])
        rate = uk / m
        Xn = X + step * sum(ca.cos(PSI + q * rate) for q in range(1, m + 1))
        Yn = Y + step * sum(ca.sin(PSI + q * rate) for q in range(1, m + 1))
        if k == 0:
            INFOn = INFO
        else:
            INFOn = INFO + int(self.blocks[k - 1]) * ca.vertcat(*[self.fim_entries(X, Y, i, k - 1) for i in range(self.N)])
        return ca.vertcat(Xn, Yn, PSI + uk, INFOn)


def _log_det(entries) -> ca.SX:
    return ca.log(entries[0] * entries[2] - entries[1] ** 2)


def stagewise_objective(sym, dynamics, s, S, blocks, rows, U: int, N: int, criterion: str = "sum") -> tuple:
    """The objective (to maximise) of node states ``s``, and each team's final information entries.

    The shaping terms (range force, soft factors) of every node, weighted by its steps, and
    the information term. ``criterion="sum"``: ``log det`` of the final information, the
    prior and every node's ``m`` measurements with the terminal ones at the final node (a
    masked team's of the terminal masks). ``"steps"``: the mean over the planned steps of each
    one's own ``log det``, ``sum_j m_j log det Phi_j + M log det Phi_terminal`` over ``span + M``.
    """
    span, H = int(sum(blocks)), len(blocks)
    objective = ca.SX(0)
    finals = []
    total = span + sym.tail
    for j in range(H):
        X, Y, _, INFO = dynamics.split(s[j])
        Pk = ca.horzcat(X, Y)
        m = int(blocks[j])
        for i in range(N):
            others = [r for r in range(U) if r not in rows[i]]
            other = Pk[others, :] if others else ca.SX(0, 2)
            P_i = Pk[rows[i], :]
            shaping = -range_force_sx(P_i, S[i, :].T, sym.betas[i]) + soft_factors_sx(P_i, sym.centers, sym.kappas, other, sym.rho)
            objective += sym.weights[i] * m * shaping / span
            if criterion == "steps" and j < H - 1:
                objective += m * _log_det(dynamics.fim_entries(X, Y, i, j)) / total
        if j == H - 1:
            for i in range(N):
                own = dynamics.fim_entries(X, Y, i, j)
                if is_masked(dynamics.team_sensors[i]):
                    terminal = dynamics.fim_entries(X, Y, i, H)
                    final = INFO[3 * i : 3 * i + 3] + m * own + sym.tail * terminal
                else:
                    terminal = own
                    final = INFO[3 * i : 3 * i + 3] + (m + sym.tail) * own
                finals.append(final)
                if criterion == "steps":
                    objective += (m * _log_det(own) + sym.tail * _log_det(terminal)) / total
                else:
                    objective += _log_det(final)
    return objective, finals
