"""The stage-wise horizon NLP's dynamics (:mod:`planner.steering.stagewise_nlp`): a node's state from the last.

A state is ``(X, Y, PSI, INFO)``: east and north positions (km) and headings of every UAV,
then each team's normalised information entries ``(a, b, c)`` gathered before the node. A
node of ``m`` steps flies an exact arc of ``m`` chords at a constant turn rate.
"""

from __future__ import annotations

import casadi as ca

from .horizon_nlp import KM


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
