"""The closed loop: events -> allocate -> measure -> estimate -> record -> plan -> certify -> move.

:func:`simulate` sets the run up, runs the loop of :mod:`planner.closed_loop.stages` once per
index and packs what the :class:`~planner.closed_loop.recorder.Recorder` kept into a
:class:`~planner.results.SimulationResult`. It also injects the faults of a scenario's
``events`` and keeps flying through every failure it meets: a lost UAV is taken out of
planning and its team re-planned without it, a sensor that drops out simply yields nothing,
a wild measurement meets the estimator's (optionally robust) loss, noisy self-positions go
to the planner and the estimator while the UAVs fly exactly, a failed horizon solve falls
back to the myopic step, and a step with no usable plan holds the UAVs' headings. What it
does in each case is tabulated in ``docs/failure-modes.md``; every such case is flagged in
the result.
"""

from __future__ import annotations

import time

import numpy as np

from ..allocation import first_combination
from ..results import SimulationResult
from ..scenario import Scenario
from ..scenario.events import event_to_dict
from ..scenario.layout import layout_of
from ..steering import GRADIENTS, MyopicPlanner, RecedingHorizonPlanner
from ..steering.safety import SafetyLayer
from .faults import EventSchedule
from .recorder import Recorder
from .stages import allocate_sensors, certify, estimate, measure, move, plan, take_losses
from .state import LoopState, TeamState

MODES = ("myopic", "horizon")


def simulate(
    scenario,
    steps: int = 2000,
    mode: str | None = None,
    seed=0,
    gradient: str = "exact",
    horizon: int = 20,
    *,
    planner=None,
    progress=None,
    loss: str = "l2",
    loss_scale: float = 3.0,
) -> SimulationResult:
    """Run the closed loop of the paper for every team.

    At every index ``k = 0..steps`` each UAV measures at ``positions[k]`` with its allocated
    sensor, each team's estimate is updated from all its measurements up to ``k``, then (for
    ``k < steps``) the planner moves every UAV to ``positions[k+1]``. Dynamic teams choose
    the sensors of index ``k`` by eq. (21) at ``positions[k]`` with the estimate of ``k-1``;
    in cumulative information mode and in horizon mode (whose objective is the information
    gathered so far plus the planned) eq. (21) maximises ``det(gathered + next)``.
    The scenario's ``events`` are injected as they fall due (:mod:`planner.scenario.events`,
    ``docs/failure-modes.md``).

    Parameters
    ----------
    scenario : Scenario
    steps : int
        Number of planning steps (``steps + 1`` measurement instants).
    mode : {"myopic", "horizon"}, optional
        Default: ``"horizon"`` if ``planner`` is a RecedingHorizonPlanner, else ``"myopic"``.
    seed : int, numpy.random.SeedSequence or numpy.random.Generator
        Seeds the measurement noise (GPS-noise events draw from a separate stream derived
        from it, so they leave the measurement noise unchanged).
    gradient : {"exact", "finite-difference"}
        Myopic steering gradient (also the horizon mode's fallback).
    horizon : int
        Horizon length H of the horizon mode.
    planner : MyopicPlanner or RecedingHorizonPlanner, optional
        A planner built for ``scenario`` to reuse (its compiled functions and solver). When
        a UAV is lost, a planner of the same kind and settings is built for the rest.
    progress : callable, optional
        Called as ``progress(k, steps)`` after each index.
    loss : {"l2", "huber", "cauchy"}
        The estimator's loss (:func:`planner.estimation.hybrid_mle`): ``"l2"`` is the
        paper's maximum likelihood; the robust losses bound the pull of wild measurements
        (at a cost per update that grows with the number of measurements).
    loss_scale : float
        Where a robust loss departs from the square, in sigma (default 3).

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError, TypeError
        Bad arguments, naming the argument.
    """

    steps, mode = _check_arguments(scenario, steps, mode, planner, gradient, horizon, progress)
    rng, event_seed = _generators(seed)
    layout = layout_of(scenario)
    if planner is None:
        planner = MyopicPlanner(scenario, gradient=gradient) if mode == "myopic" else RecedingHorizonPlanner(scenario, horizon=horizon, gradient=gradient)
    else:
        _check_planner(planner, layout)
    noise, noise_vec = scenario.noise, layout.noise_vector
    # The horizon objective counts the information gathered so far, so its planner gets the
    # priors in both information modes. The step's allocation (eq. 21) takes them in
    # cumulative mode only, in both planning modes: the same rule as the horizon's planned
    # allocations (planner.steering.horizon_forms.planned_masks). With the prior in
    # instantaneous mode too (the horizon mode before 2026-12-23), dynamic12's horizon run
    # reached 1e-3 m^2 after 487 s instead of 483, and a myopic run given it after 501 s
    # instead of 485 (seed 0).
    use_prior = scenario.information == "cumulative" or mode == "horizon"
    allocation_prior = scenario.information == "cumulative"
    schedule = EventSchedule(scenario.events, layout.n_uavs, np.random.default_rng(event_seed) if scenario.events else None)
    teams = [TeamState.start(team, sl, noise, loss, loss_scale) for team, sl in zip(scenario.teams, layout.slices)]
    loop = LoopState(
        scenario=scenario, positions=np.array(scenario.uav_positions, dtype=float), headings=np.array(scenario.uav_headings, dtype=float),
        active=np.ones(layout.n_uavs, dtype=bool), teams=teams, planner=planner, template=planner,
        plan_teams=np.arange(layout.n_teams), plan_uavs=np.arange(layout.n_uavs),
        safety=SafetyLayer(scenario, keep_out_margin=getattr(_myopic_of(planner), "keep_out_margin", None)),
    )
    emitters = np.array([team.emitter for team in teams])
    recorder = Recorder(steps, layout.n_uavs, layout.n_teams, np.concatenate([t.kinds if t.kinds is not None else first_combination(t.uavs.size) for t in teams]))
    t_start = time.perf_counter()

    for k in range(steps + 1):
        faults = schedule.due(k, loop.positions)
        take_losses(loop, faults, k, noise, layout, scenario.information == "cumulative")
        recorder.begin(k)
        for i, team in enumerate(loop.teams):
            observation = None
            if team.can_localize:
                t_alloc = time.perf_counter()
                team.allocated = allocate_sensors(team, faults.reported, faults.dropped, noise, allocation_prior)
                recorder.allocation_time[k] += time.perf_counter() - t_alloc if team.dynamic else 0.0
                observation = measure(team, team.allocated, loop.positions, faults, rng, noise_vec, k)
                estimate(team, observation)
            recorder.team(k, i, team, observation)
        recorder.index(k, loop, emitters)
        if k < steps:
            step = plan(loop, faults, mode, use_prior, layout, k, steps)
            step = certify(step, loop, faults, mode)
            move(loop, step, faults)
            recorder.step(k, step)
        if progress is not None:
            progress(k, steps)

    metadata = {
        "mode": mode,
        "seed": seed if isinstance(seed, (int, np.integer)) else None,
        "steps": steps,
        "gradient": gradient,
        "horizon": getattr(loop.planner, "horizon", horizon) if mode == "horizon" else None,
        "solver": getattr(loop.planner, "solver", None) if mode == "horizon" else None,
        "jit": bool(getattr(loop.planner, "jit_used", False)) if mode == "horizon" else None,
        "jit_steps": loop.jit_steps if mode == "horizon" else None,
        "terminal": getattr(loop.planner, "terminal", None) if mode == "horizon" else None,
        "cold_start": getattr(loop.planner, "cold_start", None) if mode == "horizon" else None,
        "proximal": getattr(loop.planner, "proximal", None) if mode == "horizon" else None,
        "split_teams": getattr(loop.planner, "split_teams", None) if mode == "horizon" else None,
        "terminal_allocation": getattr(loop.planner, "terminal_allocation", None) if mode == "horizon" else None,
        "criterion": getattr(loop.planner, "criterion", None) if mode == "horizon" else None,
        "guide": bool(getattr(loop.planner, "guide", False)) if mode == "horizon" else None,
        "solve_timeout": getattr(getattr(loop.planner, "watchdog", None), "timeout", None) if mode == "horizon" else None,
        "information": scenario.information,
        "loss": loss,
        "events": [event_to_dict(e) for e in scenario.events],
        "event_log": loop.event_log,
        "held_steps": loop.held_steps,
        "wall_time": time.perf_counter() - t_start,
    }
    return recorder.result(layout, emitters, metadata, scenario)


def _myopic_of(planner):
    return planner.myopic if isinstance(planner, RecedingHorizonPlanner) else planner


def _check_arguments(scenario, steps, mode, planner, gradient, horizon, progress) -> tuple[int, str]:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a planner.Scenario, got {type(scenario).__name__}")
    steps = _check_steps(steps)
    mode = _resolve_mode(mode, planner)
    if not isinstance(gradient, str) or gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a whole number >= 1, got {horizon!r}")
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be callable as progress(k, steps), got {type(progress).__name__}")
    return steps, mode


def _check_steps(steps) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)):
        raise TypeError(f"steps must be a whole number, got {type(steps).__name__} {steps!r}")
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    return int(steps)


def _generators(seed) -> tuple[np.random.Generator, np.random.SeedSequence | None]:
    """The measurement-noise generator and the seed of the event generator (GPS noise).

    The event generator is a separate stream, so that injecting GPS noise leaves the
    measurement noise of the run as it was.
    """
    if isinstance(seed, np.random.Generator):
        rng = seed
        base = getattr(seed.bit_generator, "seed_seq", None)
    else:
        if isinstance(seed, (bool, float, str, bytes)):
            raise TypeError(f"seed must be an int >= 0, a numpy SeedSequence or Generator, or None, got {type(seed).__name__} {seed!r}")
        try:
            base = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
            rng = np.random.default_rng(base)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"seed must be an int >= 0, a numpy SeedSequence or Generator, or None, got {seed!r}: {exc}") from exc
    if isinstance(base, np.random.SeedSequence):
        events = np.random.SeedSequence(base.entropy, spawn_key=tuple(base.spawn_key) + (0x6E5,))
    else:
        events = None
    return rng, events


def _resolve_mode(mode, planner) -> str:
    is_horizon = isinstance(planner, RecedingHorizonPlanner)
    if mode is None:
        return "horizon" if is_horizon else "myopic"
    if not isinstance(mode, str) or mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if planner is not None and (mode == "horizon") != is_horizon:
        raise ValueError(f"mode={mode!r} does not match the planner given ({type(planner).__name__}); leave mode out to follow the planner")
    return mode


def _check_planner(planner, lay) -> None:
    if not (hasattr(planner, "_plan") and hasattr(planner, "layout") and hasattr(planner, "scenario")):
        raise TypeError(f"planner must be a MyopicPlanner or RecedingHorizonPlanner, got {type(planner).__name__}")
    other = planner.layout
    same = other.team_sizes == lay.team_sizes and all(
        np.array_equal(getattr(other, name), getattr(lay, name))
        for name in ("betas", "hard_radii", "threat_centers", "threat_kappas", "noise_vector", "step_length", "max_turn", "clearance")
    )
    if not same:
        raise ValueError("planner was built for a different scenario (team sizes, betas, radii, threats, noise or flight limits differ)")
