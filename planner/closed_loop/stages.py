"""The stages of one closed-loop step, in the order the loop runs them.

1. :func:`take_losses` - events that fall due: lost UAVs leave their teams, the rest re-plan;
2. :func:`allocate_sensors` - each team's sensors for this index (eq. 21 for dynamic teams);
3. :func:`measure` - the team's noisy measurement, with sensor dropouts and wild values;
4. :func:`estimate` - the hybrid MLE update (eqs. 22-23);
5. recording - :class:`~planner.closed_loop.recorder.Recorder`;
6. :func:`plan` - the planner's next waypoint of every UAV (teams that cannot localize loiter);
7. :func:`certify` - every executed step passes the safety layer (the place for it);
8. :func:`move` - the UAVs fly the commanded displacement from where they truly are.

Each stage reads and writes the :class:`~planner.closed_loop.state.LoopState` (or one
:class:`~planner.closed_loop.state.TeamState`) and the :class:`~planner.closed_loop.faults.Faults`
of the index; none keeps anything of its own, so each can be called alone in a test.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from models._checks import MIN_RANGE, MIN_UAVS
from models.fim import build_fim
from models.measure import Measurement, build_measurement_model, wrap_angle
from models.sensors import ANGLE_KINDS, measurement_size, value_kinds

from .._kernel import BufferedFunction, thread_kernels
from ..allocation import allocate_avoiding, first_combination, out_of
from ..steering import MyopicPlanner
from ..steering.horizon_certify import discard_changed, failed_teams, failure_note, others_left_out
from ..steering.kinematics import keep_out_step
from .faults import Faults, outlier_offset
from .state import LoopState, TeamState, lose_uav

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# 1. events that fall due


def take_losses(loop: LoopState, faults: Faults, k: int, noise, layout, cumulative: bool) -> None:
    """Take the UAVs lost at ``k`` out of their teams and rebuild the planner for the rest."""
    if not faults.lost:
        return
    for u in faults.lost:
        team = loop.teams[int(layout.team_of_uav[u])]
        loop.active[u] = False
        message = lose_uav(team, u, faults.reported, noise, team.info_est if cumulative else None)
        log.warning("step %d: %s", k, message)
        loop.event_log.append({"step": k, "message": message})
    loop.replan_without_lost(layout)


# --------------------------------------------------------------------------------------------
# 2. allocation


def allocate_sensors(team: TeamState, reported: np.ndarray, dropped: dict, noise, use_prior: bool) -> tuple[str, ...]:
    """The kinds the team's UAVs report at this index.

    A fixed team keeps its kinds; a dynamic one takes the permissible combination with the
    largest det of its hybrid FIM at the reported positions and the current estimate (eq. 21;
    with ``use_prior``, of the gathered information plus the FIM), by
    :func:`planner.allocation.allocate` (exhaustive for small teams, a greedy search beyond),
    avoiding the kinds that are out unless no permissible combination does. A UAV on the
    estimate (no information to choose by) gets the first permissible combination.
    """
    if not team.dynamic:
        return team.kinds
    prior = team.info_est if use_prior else None
    P = reported[team.uavs]
    try:
        return allocate_avoiding(P, team.estimate, noise, out_of(dropped, team.uavs), fim_prior=prior)
    except ValueError:
        return first_combination(len(P))


# --------------------------------------------------------------------------------------------
# 3. measurement


@dataclass(frozen=True)
class Observation:
    """One team's measurement of an index.

    Attributes
    ----------
    record : models.Measurement
        The values, at the positions the UAVs reported, as the estimator receives them.
    members : (M,) int ndarray
        Scenario-wide indices of the UAVs that measured.
    fim : (2, 2) ndarray
        The measurement's Fisher information at the true emitter and the true positions.
    """

    record: Measurement
    members: np.ndarray
    fim: np.ndarray


def _effective(kinds: tuple[str, ...], usable: np.ndarray) -> np.ndarray:
    """Local indices of the usable UAVs whose kind still has enough usable UAVs to measure."""
    keep = usable.copy()
    for kind in set(kinds):
        members = [j for j, kd in enumerate(kinds) if kd == kind and usable[j]]
        if len(members) < MIN_UAVS[kind]:
            keep[members] = False
    return np.flatnonzero(keep)


def _build_measure_kernel(kinds: tuple[str, ...]) -> BufferedFunction:
    """``(uav_positions, emitter, noise) -> (values, covariance, hybrid FIM)`` of ``kinds``, dense, through buffers.

    It calls the models' compiled functions (:func:`build_measurement_model`, :func:`build_fim`)
    as they are, so its numbers are theirs bit for bit; one call instead of two plain ones
    saves about half a millisecond a team-step.
    """
    model, fim = build_measurement_model(kinds), build_fim(kinds)
    args = [ca.MX.sym(model.name_in(i), model.sparsity_in(i)) for i in range(model.n_in())]
    values, cov, _ = model(*args)
    return BufferedFunction(ca.Function("measure", args, [ca.densify(values), ca.densify(ca.vec(cov)), ca.densify(fim(*args))]))


def _measure_kernel(kinds: tuple[str, ...]) -> BufferedFunction:
    return thread_kernels("measure", kinds, lambda: _build_measure_kernel(kinds))


def measure(
    team: TeamState, kinds, positions: np.ndarray, faults: Faults, rng: np.random.Generator, noise_vec, k: int
) -> Observation | None:
    """The team's noisy measurement of index ``k``, or None when nothing reaches the estimator.

    A UAV measures when its kind is not out, its bearing is defined (not on the emitter, nor
    on the estimate where the estimator evaluates the noise) and enough UAVs of its kind
    measure with it. Noise is drawn from ``rng`` with the model's covariance (correlated TDOA
    and SC noise); an outlier event adds its offset to the UAV's raw observation.
    """
    uavs = team.uavs
    P_team = positions[uavs]
    P_seen = P_team if faults.reported is positions else faults.reported[uavs]
    usable = (np.hypot(*(P_team - team.emitter).T) >= MIN_RANGE) & (np.hypot(*(P_seen - team.estimate).T) >= MIN_RANGE)
    if faults.dropped:
        for j, u in enumerate(uavs):
            out = faults.dropped.get(int(u), False)
            if out is None or (out and kinds[j] in out):
                usable[j] = False
    if usable.all():
        members, eff_kinds, P_eff, P_eff_seen, eff = uavs, kinds, P_team, P_seen, None
    else:
        eff = _effective(kinds, usable)
        members, eff_kinds, P_eff, P_eff_seen = uavs[eff], tuple(kinds[j] for j in eff), P_team[eff], P_seen[eff]
    if not eff_kinds or measurement_size(eff_kinds) == 0:
        return None
    values, cov, fim = _measure_kernel(eff_kinds)(P_eff, team.emitter, noise_vec)
    try:
        chol = np.linalg.cholesky(cov.reshape(values.shape[0], values.shape[0]))
    except np.linalg.LinAlgError:
        log.warning("step %d: a team's noise covariance is not positive definite; no measurement", k)
        return None
    z = values + chol @ rng.standard_normal(values.shape[0])
    for u, sigmas in faults.outliers:
        hit = np.flatnonzero(members == u)
        if hit.size:
            z = z + outlier_offset(eff_kinds, P_eff, team.emitter, noise_vec, int(hit[0]), sigmas)
    mask = _angle_mask(eff_kinds)
    z[mask] = wrap_angle(z[mask])
    if not np.isfinite(z).all():
        return None
    # Positions of the scenario's checked state, kinds that measure (above), finite values of their shape.
    return Observation(Measurement._checked(P_eff_seen, eff_kinds, z), members, fim)


@lru_cache(maxsize=256)
def _angle_mask(kinds: tuple[str, ...]) -> np.ndarray:
    mask = np.array([kd in ANGLE_KINDS for kd in value_kinds(kinds)])
    mask.setflags(write=False)
    return mask


# --------------------------------------------------------------------------------------------
# 4. estimation


def information_from(covariance: np.ndarray) -> np.ndarray:
    """The information an estimate's covariance stands for (zero where it is not usable)."""
    if not np.all(np.isfinite(covariance)):
        return np.zeros((2, 2))
    try:
        info = np.linalg.inv(covariance)
    except np.linalg.LinAlgError:
        return np.zeros((2, 2))
    info = 0.5 * (info + info.T)
    return info if np.all(np.isfinite(info)) and np.linalg.eigvalsh(info).min() >= 0 else np.zeros((2, 2))


def estimate(team: TeamState, observation: Observation | None) -> None:
    """Add the observation to the team's MLE and update its estimate (the previous one stays on failure)."""
    if observation is None:
        return
    team.estimator.add(observation.record)
    est = team.estimator.update()
    if np.all(np.isfinite(est.position)):
        team.estimate = est.position
        team.estimator_ok = est.success
        team.info_est = information_from(est.covariance)
    else:
        team.estimator_ok = False
    team.info_true = team.info_true + observation.fim


# --------------------------------------------------------------------------------------------
# 6. planning


@dataclass
class StepPlan:
    """Where every UAV is commanded to fly this step, in the positions the UAVs reported.

    Attributes
    ----------
    positions, headings : (U, 2), (U,) ndarray
        Commanded waypoints (m) and headings (rad); rows of UAVs that do not move are their
        current reported positions and headings.
    planned, loitering : (U,) bool ndarray
        UAVs the planner moved; UAVs of teams that cannot localize, turning at the limit.
    unsafe : (U,) bool ndarray
        UAVs the safety layer found no admissible heading for (set by :func:`certify`).
    keep_out_active : (U,) bool ndarray
    singular : (N,) bool ndarray
    status : str
    iterations : int
    solver_time, plan_time : float, s
    fallback : bool
    """

    positions: np.ndarray
    headings: np.ndarray
    planned: np.ndarray
    loitering: np.ndarray
    keep_out_active: np.ndarray
    singular: np.ndarray
    status: str = ""
    iterations: int = 0
    solver_time: float = 0.0
    plan_time: float = 0.0
    fallback: bool = False
    unsafe: np.ndarray | None = None
    planner_args: tuple | None = None


@dataclass(frozen=True)
class _FallbackPlan:
    positions: np.ndarray
    headings: np.ndarray
    keep_out_active: np.ndarray
    singular: np.ndarray
    solve_time: float
    status: str
    fallback: bool = True
    iterations: int = 0
    solver_time: float = 0.0


def _call_planner(planner, mode: str, P, H, S, team_sensors, priors, steps_left=None):
    """One planning call; in horizon mode a solver that raises falls back to the myopic step.

    ``steps_left``: the steps the mission has left, which a horizon planner's objective may
    count (``terminal="time_left"``); passed only to a planner whose objective counts them.
    """
    try:
        if mode == "horizon" and getattr(planner, "terminal", None) == "time_left":
            return planner._plan(P, H, S, team_sensors, priors, steps_left=steps_left)
        return planner._plan(P, H, S, team_sensors, priors)
    except RuntimeError as exc:  # CasADi reports solver and evaluation errors as RuntimeError
        if mode != "horizon":
            raise
        t0 = time.perf_counter()
        log.warning("horizon solve raised (%s); falling back to the myopic step", exc)
        myopic = getattr(planner, "myopic", None)
        if not isinstance(myopic, MyopicPlanner):
            myopic = MyopicPlanner(planner.scenario)
        step = myopic._plan(P, H, S, team_sensors, np.zeros_like(priors))
        return _FallbackPlan(
            step.positions, step.headings, step.keep_out_active, step.singular, time.perf_counter() - t0, f"error: {exc}"[:200]
        )


def _planned(loop: LoopState, faults: Faults, out: StepPlan, mode: str, use_priors: bool, k: int, step_length: float, steps_left=None) -> None:
    """The planner's step for the UAVs it plans, written into ``out``."""
    reported, H = faults.reported, loop.headings
    priors = loop.priors(use_priors)
    kinds = tuple(team.allocated for team in loop.teams)
    if loop.full_plan:
        args = (reported, H, loop.estimates, kinds, priors)
    else:
        teams, uavs = loop.plan_teams, loop.plan_uavs
        args = (reported[uavs], H[uavs], loop.estimates[teams], tuple(kinds[i] for i in teams), priors[teams])
    out.planner_args = args
    if hasattr(loop.planner, "sensors_out"):  # the horizon planner allocates the measurements it plans
        loop.planner.sensors_out = out_of(faults.dropped, loop.plan_uavs)
    plan = _call_planner(loop.planner, mode, *args, steps_left=steps_left)
    step_P, step_H = plan.positions, plan.headings
    bad = ~(np.all(np.isfinite(step_P), axis=1) & np.isfinite(step_H))
    if bad.any():
        # No usable plan for these UAVs: hold their headings for this step.
        loop.held_steps += int(bad.sum())
        log.warning("step %d: non-finite plan for UAVs %s; holding their headings", k, loop.plan_uavs[bad].tolist())
        step_H = np.where(bad, args[1], step_H)
        step_P = np.where(bad[:, None], args[0] + step_length * np.stack([np.cos(step_H), np.sin(step_H)], axis=1), step_P)
    uavs = loop.plan_uavs
    out.positions[uavs] = step_P
    out.headings[uavs] = step_H
    out.planned[uavs] = True
    out.keep_out_active[uavs] = plan.keep_out_active
    out.singular[loop.plan_teams] = plan.singular
    out.status = getattr(plan, "status", "")
    out.iterations = getattr(plan, "iterations", 0)
    out.solver_time = getattr(plan, "solver_time", 0.0)
    out.fallback = getattr(plan, "fallback", False)
    out.plan_time = getattr(plan, "solve_time", 0.0)
    loop.jit_steps += bool(getattr(plan, "jit", False))


def _loiter(loop: LoopState, faults: Faults, out: StepPlan, layout) -> None:
    """UAVs of teams that cannot localize turn at the limit, outside the keep-out of the estimate they hold."""
    for i, team in enumerate(loop.teams):
        if team.can_localize or not team.uavs.size:
            out.singular[i] = out.singular[i] or not team.can_localize
            continue
        out.singular[i] = True
        u = team.uavs
        H = loop.headings
        moved, turned, constrained = keep_out_step(
            faults.reported[u], H[u], H[u] + layout.max_turn, np.tile(team.estimate, (u.size, 1)),
            np.full(u.size, layout.hard_radii[i]), step_length=layout.step_length, max_turn=layout.max_turn,
            margin=layout.step_length,
        )
        out.positions[u] = moved
        out.headings[u] = turned
        out.loitering[u] = True
        out.keep_out_active[u] = constrained


def plan(loop: LoopState, faults: Faults, mode: str, use_priors: bool, layout, k: int, steps: int | None = None) -> StepPlan:
    """The next waypoint of every UAV: the planner's for the teams that localize, a loiter for the rest.

    ``steps``: the run's number of steps (the planner is told ``steps - k`` are left).
    """
    U, N = layout.n_uavs, layout.n_teams
    t0 = time.perf_counter()
    out = StepPlan(
        positions=faults.reported.copy(), headings=loop.headings.copy(), planned=np.zeros(U, dtype=bool),
        loitering=np.zeros(U, dtype=bool), keep_out_active=np.zeros(U, dtype=bool), singular=np.zeros(N, dtype=bool),
    )
    if loop.planner is not None:
        _planned(loop, faults, out, mode, use_priors, k, layout.step_length, None if steps is None else steps - k)
    _loiter(loop, faults, out, layout)
    if loop.planner is None:
        out.plan_time = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------------------------
# 7. certification


def certify(step: StepPlan, loop: LoopState, faults: Faults, mode: str = "myopic") -> StepPlan:
    """Every executed step passes the safety layer here, between planning and moving.

    The layer (:mod:`planner.steering.safety`) keeps each moving UAV's proposed heading if
    the step is admissible on its chords, and otherwise takes the admissible heading closest
    to it. In horizon mode a first step the layer does not certify is replaced by the
    myopic step (for the teams whose own step fails, where the teams were planned apart:
    :func:`planner.steering.horizon_certify.failed_teams`), then certified, and the step
    says so (``fallback``, ``status``).
    """
    layer = loop.safety
    moving = step.planned | step.loitering
    reported, H, S = faults.reported, loop.headings, loop.estimates
    kwargs = dict(active=moving, gps_sigma=faults.gps_sigma)
    kept = np.zeros(moving.shape, dtype=bool)
    if mode == "horizon" and layer.enforcing and step.planned.any() and not step.fallback:
        if layer.admissible(reported, H, step.headings, S, proposed_positions=step.positions, **kwargs):
            step.unsafe = np.zeros(moving.shape, dtype=bool)
            return step
        kept = _myopic_instead(step, loop, faults)
    safe = layer.certify(reported, H, step.headings, S, proposed_positions=step.positions, **kwargs)
    if kept.any():
        team_of = np.full(moving.shape, -1)
        team_of[loop.plan_uavs] = loop.planner.layout.team_of_uav
        discard_changed(loop.planner, kept, safe.changed, team_of)
    step.positions[moving] = safe.positions[moving]
    step.headings[moving] = safe.headings[moving]
    step.unsafe = safe.unsafe & moving
    return step


def _myopic_instead(step: StepPlan, loop: LoopState, faults: Faults) -> np.ndarray:
    """The horizon step failed certification: the planned UAVs of the failing teams take the myopic step.

    Returns the (U,) UAVs whose planned step is kept (of the teams whose own step passes,
    where the teams were planned apart).
    """
    planner, layer = loop.planner, loop.safety
    P, H, S, kinds, priors = step.planner_args
    layout, uavs = planner.layout, loop.plan_uavs
    moving = step.planned | step.loitering

    def alone(i):
        return layer.admissible(faults.reported, loop.headings, step.headings, loop.estimates, active=others_left_out(layout, i, moving, uavs),
                                gps_sigma=faults.gps_sigma, proposed_positions=step.positions, commit=False)

    failed = failed_teams(planner, alone)
    mine = np.ones(uavs.size, dtype=bool) if failed is None else failed[layout.team_of_uav]
    myopic = planner.myopic._plan(P, H, S, kinds, np.zeros_like(priors))
    step.positions[uavs[mine]] = myopic.positions[mine]
    step.headings[uavs[mine]] = myopic.headings[mine]
    step.keep_out_active[uavs[mine]] = myopic.keep_out_active[mine]
    step.fallback = True
    step.status = failure_note(step.status, planner, failed)
    planner.discard_plan(None if failed is None else np.flatnonzero(failed))  # the plan was not flown: warm-start afresh
    kept = np.zeros(step.planned.shape, dtype=bool)
    kept[uavs[~mine]] = True
    return kept


# --------------------------------------------------------------------------------------------
# 8. moving


def move(loop: LoopState, step: StepPlan, faults: Faults) -> None:
    """Fly the step: each UAV flies the commanded displacement from where it truly is."""
    P, reported = loop.positions, faults.reported
    new_P, new_H = P.copy(), loop.headings.copy()
    planned = step.planned
    step_P = step.positions[planned]
    if faults.gps_sigma is not None:
        noisy = faults.gps_sigma[planned] > 0
        step_P = np.where(noisy[:, None], P[planned] + (step_P - reported[planned]), step_P)
    new_P[planned] = step_P
    new_H[planned] = step.headings[planned]
    loiter = step.loitering
    new_P[loiter] = P[loiter] + (step.positions[loiter] - reported[loiter])
    new_H[loiter] = step.headings[loiter]
    loop.positions, loop.headings = new_P, new_H
