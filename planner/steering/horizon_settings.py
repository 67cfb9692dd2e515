"""The receding-horizon planner's options, checked and put in their working form.

:func:`horizon_settings` checks every keyword argument of
:class:`~planner.steering.horizon.RecedingHorizonPlanner` (in the order the planner always
checked them, so the first bad option is the one named) and returns a
:class:`HorizonSettings`: the values the planner keeps, with defaults filled in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models._checks import as_float

from .guide import GuideUnsupported, unsupported
from .horizon_nlp import default_blocks
from .jit import auto_jit_enabled
from .stagewise_nlp import SOLVERS

COLD_STARTS = ("ipopt", "fatrop")
"""Which solver takes a cold start of ``solver="fatrop"`` (``cold_start``)."""

DEFAULT_PROXIMAL = 1e-3
"""The proximal weight of fatrop's solves (``proximal``), per rad^2 of node turn."""

TERMINAL_SPANS = 4.5
"""``terminal="fixed"`` without ``terminal_steps``: the final node counts this many spans of measurements (360 at
H = 20). 3 (240) reached 1e-4 m^2 on Fig. 1a's team 1 3-6 s after the myopic step; 4.5 reaches it 15-16 s before,
with every other team of the shipped scenarios no later at either level (docs/horizon.md, *The terminal node's
weight*); 6 (480) reached 1e-3 m^2 on ``dynamic12`` 2 s after the myopic step."""

TERMINALS = ("fixed", "time_left")
"""What the horizon NLP's final node counts for the mission after the horizon (``terminal``)."""

CRITERIA = ("sum", "steps")
"""What the horizon NLP's information term is (``criterion``): the log det of the prior and all the
information the plan gathers, or the mean over the planned steps of each step's own log det."""

TERMINAL_ALLOCATIONS = ("final", "nodes", "current")
"""The kinds of a dynamic team's planned measurements (``terminal_allocation``): the terminal ones
of eq. (21) at the previous plan's final node, those and every node's at the previous plan's
nodes, or the step's allocation everywhere."""


@dataclass(frozen=True)
class HorizonSettings:
    """The checked options of one planner (see :class:`~planner.steering.horizon.RecedingHorizonPlanner`).

    Attributes
    ----------
    horizon : int
    solver : str
    min_separation : float, m
        The scenario's where the option was not given.
    constraint_set : str
        ``"all"`` or ``"adaptive"``, the solver's default where not given.
    blocks : tuple of int
        Steps per node of the full horizon.
    circle_blocks : tuple of int or None
        Steps per node while circling (``circle_horizon`` given).
    circle_horizon : int or None
    circle_distance : float, m
    terminal_steps : float
        The fixed terminal count (:data:`TERMINAL_SPANS` spans of ``blocks`` where not given).
    fixed_terminal : bool
        ``terminal_steps`` was given.
    cold_start : str
        The solver of a cold start: ``"ipopt"`` (the default with either solver) or ``"fatrop"``.
    proximal : float
        The proximal weight of fatrop's solves (:data:`DEFAULT_PROXIMAL` where not given;
        0 with IPOPT).
    split_teams : bool
        Plan each team with its own NLP while the teams are far apart
        (:mod:`~planner.steering.horizon_split`).
    terminal_allocation : str
        One of :data:`TERMINAL_ALLOCATIONS`.
    guide : bool
        Fly far-out fixed teams by the mission guide (:mod:`~planner.steering.guide`).
    arguments : dict
        The keyword arguments as given (``constraint_set`` with its default filled in): what
        :meth:`~planner.steering.horizon.RecedingHorizonPlanner.for_scenario` passes on.
    """

    horizon: int
    solver: str
    jit: bool | str
    min_separation: float
    constraint_set: str
    blocks: tuple
    circle_blocks: tuple | None
    circle_horizon: int | None
    circle_distance: float
    hard_threats: bool
    warm_start: bool
    terminal_steps: float
    fixed_terminal: bool
    terminal: str
    cold_start: str
    proximal: float
    split_teams: bool
    terminal_allocation: str
    criterion: str
    solve_timeout: float | None
    guide: bool
    arguments: dict


def _check_flags(solver_options, ipopt_options, **flags) -> None:
    for name, options in (("solver_options", solver_options), ("ipopt_options", ipopt_options)):
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"{name} must be a dict, got {type(options).__name__}")
    for name, flag in flags.items():
        if not isinstance(flag, (bool, np.bool_)):
            raise TypeError(f"{name} must be True or False, got {type(flag).__name__} {flag!r}")


def _jit_mode(jit, solver: str) -> bool | str:
    """The planner's ``jit`` checked: True or False, or ``"auto"`` where it can apply (fatrop, a compiler, ``UAVPLAN_JIT`` not off), else False."""
    if isinstance(jit, str) and jit == "auto":
        return "auto" if solver == "fatrop" and auto_jit_enabled() else False
    if not isinstance(jit, (bool, np.bool_)):
        raise TypeError(f"jit must be True, False or 'auto', got {type(jit).__name__} {jit!r}")
    if jit and solver != "fatrop":
        raise ValueError("jit applies to solver='fatrop' (IPOPT solves the lifted NLP in the virtual machine)")
    return bool(jit)


def _check_blocks(blocks, horizon: int) -> tuple:
    if blocks is None:
        blocks = default_blocks(horizon)
    try:
        blocks = tuple(int(b) for b in blocks) if not isinstance(blocks, str) else blocks
    except (TypeError, ValueError) as exc:
        raise TypeError(f"blocks must be a sequence of {horizon} whole step counts, got {blocks!r}") from exc
    if isinstance(blocks, str) or len(blocks) != horizon or blocks[0] != 1 or any(b < 1 for b in blocks):
        raise ValueError(f"blocks must give {horizon} whole step counts >= 1, the first 1, got {blocks!r}")
    return blocks


def _check_guide(scenario, hard_threats, split_teams) -> None:
    why = unsupported(scenario) + (["every threat a hard circle (hard_threats=True)"] if hard_threats else [])
    if why:
        raise GuideUnsupported(f"guide=True plans no {' or '.join(why)}: this scenario has them (use guide=False)")
    if not split_teams and len(scenario.teams) > 1:
        raise GuideUnsupported("guide=True plans the teams it does not guide team by team: it needs split_teams=True")


def horizon_settings(scenario, horizon, *, solver, solver_options, jit, gradient, min_separation, hard_threats, warm_start, blocks,
                     terminal_steps, terminal, ipopt_options, circle_horizon, circle_distance, constraint_set, rescue, cold_start,
                     proximal=None, split_teams=True, terminal_allocation="final", criterion="sum", solve_timeout=None,
                     guide=False) -> HorizonSettings:
    """Check the planner's options (raising on the first bad one) and fill in their defaults."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a whole number >= 1, got {horizon!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    separation = scenario.min_separation if min_separation is None else as_float("min_separation", min_separation, nonnegative=True)
    jit = _jit_mode(jit, solver)
    _check_flags(solver_options, ipopt_options, hard_threats=hard_threats, warm_start=warm_start, rescue=rescue,
                 split_teams=split_teams, guide=guide)
    if guide:
        _check_guide(scenario, hard_threats, split_teams)
    if terminal not in TERMINALS:
        raise ValueError(f"terminal must be one of {TERMINALS}, got {terminal!r}")
    if terminal == "time_left" and terminal_steps is not None:
        raise ValueError("terminal_steps applies to terminal='fixed'; terminal='time_left' counts the steps left in the mission")
    if terminal_allocation not in TERMINAL_ALLOCATIONS:
        raise ValueError(f"terminal_allocation must be one of {TERMINAL_ALLOCATIONS}, got {terminal_allocation!r}")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    if criterion == "steps" and scenario.information != "instantaneous":
        raise ValueError("criterion='steps' is the instantaneous criterion over the horizon: it needs information = 'instantaneous' "
                         f"(this scenario's is {scenario.information!r}; use criterion='sum')")
    if solve_timeout is not None:
        solve_timeout = as_float("solve_timeout", solve_timeout, positive=True)
        if solver != "fatrop":
            raise ValueError("solve_timeout applies to solver='fatrop' (IPOPT bounds its own time: ipopt_options max_wall_time)")
    if constraint_set is None:
        constraint_set = "all" if solver == "fatrop" else "adaptive"
    if constraint_set not in ("all", "adaptive"):
        raise ValueError(f"constraint_set must be 'all' or 'adaptive', got {constraint_set!r}")
    if cold_start not in COLD_STARTS or (solver == "ipopt" and cold_start != "ipopt"):
        allowed = COLD_STARTS if solver == "fatrop" else ("ipopt",)
        raise ValueError(f"cold_start must be one of {allowed} with solver={solver!r}, got {cold_start!r}")
    if proximal is None:
        weight = DEFAULT_PROXIMAL if solver == "fatrop" else 0.0
    else:
        weight = as_float("proximal", proximal, nonnegative=True)
        if solver != "fatrop" and weight != 0.0:
            raise ValueError(f"proximal applies to solver='fatrop' (the lifted NLP has no proximal term), got {proximal!r}")
    arguments = dict(horizon=horizon, solver=solver, solver_options=solver_options, jit=jit, gradient=gradient,
                     min_separation=min_separation, hard_threats=hard_threats, warm_start=warm_start, blocks=blocks,
                     terminal_steps=terminal_steps, terminal=terminal, ipopt_options=ipopt_options, circle_horizon=circle_horizon,
                     circle_distance=circle_distance, constraint_set=constraint_set, rescue=rescue,
                     cold_start=cold_start, proximal=proximal, split_teams=split_teams, terminal_allocation=terminal_allocation,
                     criterion=criterion, solve_timeout=solve_timeout, guide=guide)
    full = _check_blocks(blocks, int(horizon))
    circle_blocks = None
    if circle_horizon is not None:
        if isinstance(circle_horizon, bool) or not isinstance(circle_horizon, (int, np.integer)) or not 1 <= circle_horizon <= horizon:
            raise ValueError(f"circle_horizon must be a whole number in [1, horizon], got {circle_horizon!r}")
        circle_blocks = default_blocks(int(circle_horizon))
    distance = as_float("circle_distance", circle_distance, nonnegative=True)
    fixed = TERMINAL_SPANS * int(sum(full)) if terminal_steps is None else as_float("terminal_steps", terminal_steps, nonnegative=True)
    return HorizonSettings(
        horizon=int(horizon), solver=solver, jit=jit, min_separation=separation, constraint_set=constraint_set, blocks=full,
        circle_blocks=circle_blocks, circle_horizon=None if circle_horizon is None else int(circle_horizon), circle_distance=distance,
        hard_threats=bool(hard_threats), warm_start=bool(warm_start), terminal_steps=fixed, fixed_terminal=terminal_steps is not None,
        terminal=terminal, cold_start=cold_start, proximal=weight, split_teams=bool(split_teams),
        terminal_allocation=terminal_allocation, criterion=criterion, solve_timeout=solve_timeout, guide=bool(guide), arguments=arguments,
    )


def terminal_count(terminal: str, terminal_steps: float | None, span: int, steps_left=None) -> float:
    """The terminal parameter ``M`` of :meth:`~planner.steering.horizon.RecedingHorizonPlanner.terminal_count`.

    ``terminal_steps`` None: :data:`TERMINAL_SPANS` spans (``terminal="fixed"``); ``steps_left`` is checked
    (a whole number >= 0) where ``terminal="time_left"`` needs it.
    """
    if terminal == "fixed":
        return terminal_steps if terminal_steps is not None else TERMINAL_SPANS * span
    if steps_left is None:
        raise ValueError("terminal='time_left' needs the steps left in the mission: plan(..., steps_left=N)")
    if isinstance(steps_left, bool) or not isinstance(steps_left, (int, np.integer)) or steps_left < 0:
        raise ValueError(f"steps_left must be a whole number >= 0, got {steps_left!r}")
    return float(max(int(steps_left) - span, 0))
