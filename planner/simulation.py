"""The closed loop: measure -> estimate -> plan -> move -> allocate, for every team each step.

:func:`simulate` also injects the faults of a scenario's ``events`` (:mod:`planner.events`)
and keeps flying through every failure it meets: a lost UAV is taken out of planning and
its team re-planned without it, a sensor that drops out simply yields nothing, a wild
measurement meets the estimator's (optionally robust) loss, noisy self-positions go to the
planner and the estimator while the UAVs fly exactly, a failed horizon solve falls back to
the myopic step, and a step with no usable plan holds the UAVs' headings. What it does in
each case is tabulated in ``docs/failure-modes.md``; every such case is flagged in the result.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, fields

import numpy as np

from models._checks import MIN_RANGE, MIN_UAVS
from models.fim import build_fim
from models.measure import Measurement, build_measurement_model, wrap_angle
from models.noise import GAMMA, SCAN_RATE, SIGMA_AOA, SIGMA_SC, SIGMA_TDOA
from models.sensors import ANGLE_KINDS, BLOCK_ORDER, measurement_size, uav_indices, value_kinds

from ._structure import layout_of
from .allocation import allocate, allocation_dets, is_permissible, permissible_combinations
from .estimation import HybridMLE
from .events import GpsNoise, MeasurementOutlier, SensorDropout, UavLost, event_to_dict
from .kinematics import keep_out_step
from .myopic import GRADIENTS, MyopicPlanner

log = logging.getLogger(__name__)

MODES = ("myopic", "horizon")


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Everything a closed-loop run produced, as plain arrays (U UAVs, N teams, k = 0..steps).

    Attributes
    ----------
    positions : (steps+1, U, 2) ndarray, m
        All UAVs, teams in order, UAVs in team order (true positions; a lost UAV stays where
        it was lost).
    headings : (steps+1, U) ndarray, rad
        ``headings[k]`` is the direction flown into ``positions[k]``.
    sensors : (steps+1, U) ndarray of str
        The sensor allocated to each UAV at index k (a lost UAV keeps its last one; whether
        it actually measured is :attr:`measured`).
    estimates : (steps+1, N, 2) ndarray, m
        Each team's emitter estimate after the measurements up to k.
    area_1sigma : (steps+1, N) ndarray, m^2
        ``pi / sqrt(det)`` of the cumulative Fisher information at the true emitter
        (``inf`` while it is singular).
    squared_error : (steps+1, N) ndarray, m^2
        ``||estimate - emitter||^2``.
    crlb_trace : (steps+1, N) ndarray, m^2
        Trace of the inverse cumulative Fisher information at the true emitter.
    instant_area_1sigma, instant_crlb_trace : (steps+1, N) ndarray, m^2
        The same from the measurement of step k alone (``inf`` where it is singular or
        there was none).
    estimator_success : (steps+1, N) bool ndarray
        Whether the MLE converged at k (if not, the previous estimate was kept; at a step
        without any measurement, the previous step's flag).
    planning_time : (steps,) ndarray, s
        Wall time of each planning call (all teams).
    keep_out_active : (steps, U) bool ndarray
        Steps where the keep-out rule changed a UAV's heading.
    singular : (steps, N) bool ndarray
        Steps where a team's information was singular and its UAVs held their headings
        (also every step at which the team cannot localize at all).
    solver_status : (steps,) ndarray of str
        Horizon mode: IPOPT's return status of each step ("" in myopic mode).
    solver_iterations : (steps,) int ndarray
        Horizon mode: IPOPT iterations (0 in myopic mode).
    solver_time : (steps,) ndarray, s
        Horizon mode: IPOPT wall time (0 in myopic mode).
    fallback : (steps,) bool ndarray
        Horizon mode: steps that fell back to the myopic step.
    active : (steps+1, U) bool ndarray
        False from the index at which a UAV is lost (``UavLost`` event) on.
    measured : (steps+1, U) bool ndarray
        Whether the UAV's measurement of index k reached its team's estimator (False when
        lost, in a sensor dropout, when the rest of its kind could not measure with it, or
        at a degenerate geometry: the UAV exactly on the emitter or on its estimate).
    can_localize : (steps+1, N) bool ndarray
        Whether the team's remaining UAVs have a permissible sensor combination at k. A team
        that cannot localize keeps its estimate, and its UAVs loiter (turn at the limit).
    team_of_uav : (U,) int ndarray
    emitters : (N, 2) ndarray, m
        The true emitters.
    metadata : dict
        mode, seed, steps, gradient, horizon, information, loss, wall time, the events
        injected (``events``), what the loop did about them (``event_log``: a list of
        ``{"step", "message"}``) and ``held_steps`` (UAV-steps whose plan was not finite
        and whose heading was held instead).
    scenario : Scenario or None
        The scenario that was run.
    """

    positions: np.ndarray
    headings: np.ndarray
    sensors: np.ndarray
    estimates: np.ndarray
    area_1sigma: np.ndarray
    squared_error: np.ndarray
    crlb_trace: np.ndarray
    instant_area_1sigma: np.ndarray
    instant_crlb_trace: np.ndarray
    estimator_success: np.ndarray
    planning_time: np.ndarray
    keep_out_active: np.ndarray
    singular: np.ndarray
    solver_status: np.ndarray
    solver_iterations: np.ndarray
    solver_time: np.ndarray
    fallback: np.ndarray
    active: np.ndarray
    measured: np.ndarray
    can_localize: np.ndarray
    team_of_uav: np.ndarray
    emitters: np.ndarray
    metadata: dict = field(default_factory=dict)
    scenario: object = None

    # Names of the array fields, in order (what result.npz holds).
    @classmethod
    def array_fields(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.name not in ("metadata", "scenario"))

    def save(self, out_dir) -> None:
        """Write ``result.npz`` and ``result.json`` into ``out_dir`` (see :mod:`planner.results_io`)."""
        from .results_io import save_result

        save_result(self, out_dir)

    @classmethod
    def load(cls, out_dir) -> "SimulationResult":
        """Read back what :meth:`save` (or ``uavplan run``) wrote into ``out_dir``."""
        from .results_io import load_result

        return load_result(out_dir)

    @property
    def steps(self) -> int:
        return self.positions.shape[0] - 1

    @property
    def rmse(self) -> np.ndarray:
        """``(steps+1, N)`` root of :attr:`squared_error`, m."""
        return np.sqrt(self.squared_error)


def _info_stats(F: np.ndarray) -> tuple[float, float]:
    """``(pi / sqrt(det F), trace F^-1)`` of a 2 x 2 information matrix; ``inf`` where singular."""
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    if not det > 1e-14 * (F[0, 0] + F[1, 1]) ** 2 or not math.isfinite(det):
        return math.inf, math.inf
    return math.pi / math.sqrt(det), (F[0, 0] + F[1, 1]) / det


def _check_steps(steps) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)):
        raise TypeError(f"steps must be a whole number, got {type(steps).__name__} {steps!r}")
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    return int(steps)


def _information_from(covariance: np.ndarray) -> np.ndarray:
    """The information an estimate's covariance stands for (zero where it is not usable)."""
    if not np.all(np.isfinite(covariance)):
        return np.zeros((2, 2))
    try:
        info = np.linalg.inv(covariance)
    except np.linalg.LinAlgError:
        return np.zeros((2, 2))
    info = 0.5 * (info + info.T)
    return info if np.all(np.isfinite(info)) and np.linalg.eigvalsh(info).min() >= 0 else np.zeros((2, 2))


# --------------------------------------------------------------------------------------------
# argument checks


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
    from .horizon import RecedingHorizonPlanner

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


# --------------------------------------------------------------------------------------------
# faults


class _Schedule:
    """The scenario's events, indexed for cheap per-step look-ups."""

    def __init__(self, events, n_uavs: int):
        self.lost: dict[int, list[int]] = {}
        self.outliers: dict[int, list[tuple[int, float]]] = {}
        self.dropouts: list[SensorDropout] = []
        self.gps: list[GpsNoise] = []
        for event in events:
            if isinstance(event, UavLost):
                self.lost.setdefault(event.step, []).append(event.uav)
            elif isinstance(event, MeasurementOutlier):
                self.outliers.setdefault(event.step, []).append((event.uav, event.sigmas))
            elif isinstance(event, SensorDropout):
                self.dropouts.append(event)
            elif isinstance(event, GpsNoise):
                self.gps.append(event)
        self.n_uavs = n_uavs

    def dropped(self, k: int) -> dict[int, frozenset | None]:
        """UAV -> the kinds out at ``k`` (``None``: every kind)."""
        out: dict[int, frozenset | None] = {}
        for d in self.dropouts:
            if d.active_at(k):
                if d.kind is None or out.get(d.uav, frozenset()) is None:
                    out[d.uav] = None
                else:
                    out[d.uav] = out.get(d.uav, frozenset()) | {d.kind}
        return out

    def gps_sigma(self, k: int) -> np.ndarray | None:
        """(U,) standard deviation of each UAV's reported position at ``k`` (None: exact)."""
        var = None
        for g in self.gps:
            if g.sigma > 0 and g.active_at(k):
                var = np.zeros(self.n_uavs) if var is None else var
                if g.uav is None:
                    var += g.sigma**2
                else:
                    var[g.uav] += g.sigma**2
        return None if var is None else np.sqrt(var)


def _outlier_offset(kinds: tuple[str, ...], P: np.ndarray, emitter: np.ndarray, noise_vec: np.ndarray, j: int, sigmas: float) -> np.ndarray:
    """Error of every stacked value when UAV ``j``'s own raw observation is off by ``sigmas`` sigma.

    The raw observations behind the values (``models.sensors``): an AOA bearing with
    variance ``sigma_A^2 r^gamma``; a TDOA arrival time, as a range, with ``sigma_TD^2
    r^gamma`` (the values are differences to the first TDOA UAV); an SC beam-passage time,
    as an angle, with ``omega^2 sigma_S^2 r^gamma`` (the values are differences of
    consecutive SC UAVs).
    """
    r_gamma_half = float(np.hypot(*(P[j] - emitter))) ** (0.5 * noise_vec[GAMMA])
    scale = {
        "AOA": noise_vec[SIGMA_AOA],
        "TDOA": noise_vec[SIGMA_TDOA],
        "SC": noise_vec[SCAN_RATE] * noise_vec[SIGMA_SC],
    }[kinds[j]]
    error = sigmas * scale * r_gamma_half
    blocks = []
    for kind in BLOCK_ORDER:
        members = uav_indices(kinds, kind)
        n = len(members)
        if n < MIN_UAVS[kind]:
            continue
        block = np.zeros(n if kind == "AOA" else n - 1)
        if kind == kinds[j]:
            p = members.index(j)
            if kind == "AOA":
                block[p] = error
            elif kind == "TDOA":
                if p == 0:
                    block[:] = -error  # the reference: every range difference moves
                else:
                    block[p - 1] = error
            else:  # SC: alpha_m = theta_{m+1} - theta_m
                if p >= 1:
                    block[p - 1] += error
                if p <= n - 2:
                    block[p] -= error
        blocks.append(block)
    return np.concatenate(blocks) if blocks else np.zeros(0)


def _effective(kinds: tuple[str, ...], usable: np.ndarray) -> np.ndarray:
    """Local indices of the usable UAVs whose kind still has enough usable UAVs to measure."""
    keep = usable.copy()
    for kind in set(kinds):
        members = [j for j, kd in enumerate(kinds) if kd == kind and usable[j]]
        if len(members) < MIN_UAVS[kind]:
            keep[members] = False
    return np.flatnonzero(keep)


@dataclass
class _TeamState:
    """What the loop knows of one team's remaining UAVs and their sensors."""

    uavs: np.ndarray  # scenario-wide indices of the active UAVs, team order
    dynamic: bool
    kinds: tuple[str, ...] | None  # fixed kinds of `uavs` (None for a dynamic team)
    combos: tuple | None  # a dynamic team's permissible combinations for len(uavs)
    can_localize: bool = True


def _lose(state: _TeamState, u: int, P_rep, estimate, noise, prior) -> str:
    """Take UAV ``u`` out of its team; return what became of the team."""
    keep = state.uavs != u
    position = int(np.flatnonzero(~keep)[0])
    state.uavs = state.uavs[keep]
    K = state.uavs.size
    if state.dynamic:
        try:
            state.combos = permissible_combinations(K) if K else None
        except ValueError:
            state.combos = None
        state.can_localize = state.combos is not None
        if not state.can_localize:
            return f"UAV {u} lost; its dynamic team of {K} UAV(s) cannot localize: estimate held, remaining UAVs loiter"
        return f"UAV {u} lost; its dynamic team re-allocates among {K} UAVs"
    kinds = state.kinds[:position] + state.kinds[position + 1 :]
    if K and is_permissible(kinds):
        state.kinds = kinds
        return f"UAV {u} lost; its team goes on with {kinds}"
    try:
        combos = permissible_combinations(K) if K else ()
    except ValueError:
        combos = ()
    if not combos:
        state.kinds = kinds
        state.can_localize = False
        return f"UAV {u} lost; the remaining {kinds} cannot localize and no combination of {K} UAV(s) can: estimate held, remaining UAVs loiter"
    try:
        state.kinds = allocate(P_rep[state.uavs], estimate, noise, combos, fim_prior=prior)
    except ValueError:  # a UAV on the estimate: no information to choose by
        state.kinds = combos[0]
    return f"UAV {u} lost; the remaining {kinds} cannot localize, the team switches to {state.kinds} (eq. 21)"


def _reduced(scenario, states: list[_TeamState], lay):
    """The scenario of the UAVs still planned: (scenario or None, team indices, UAV indices)."""
    from .scenario import Team

    teams, team_ids, uavs = [], [], []
    for i, (team, state) in enumerate(zip(scenario.teams, states)):
        if not state.can_localize:
            continue
        local = state.uavs - lay.slices[i].start
        # The start positions of the remaining UAVs passed the team's checks once: a subset
        # of them passes again. Only the planner's structure (sizes, betas, radii) matters.
        teams.append(
            Team(
                emitter=team.emitter,
                initial_guess=team.initial_guess,
                uav_positions=team.uav_positions[local],
                sensors="dynamic" if state.dynamic else state.kinds,
                beta=team.beta,
                hard_radius=team.hard_radius,
                uav_headings=team.uav_headings[local],
                name=team.name,
            )
        )
        team_ids.append(i)
        uavs.extend(state.uavs.tolist())
    if not teams:
        return None, np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    reduced = scenario.replace(teams=tuple(teams), events=())
    return reduced, np.array(team_ids, dtype=int), np.array(uavs, dtype=int)


def _planner_like(planner, scenario):
    """A planner of the same kind and settings as ``planner``, built for ``scenario``."""
    if hasattr(planner, "for_scenario"):
        return planner.for_scenario(scenario)
    # type(planner): a subclass keeps its own behaviour (same constructor assumed).
    if isinstance(planner, MyopicPlanner):
        return type(planner)(scenario, gradient=planner.gradient, delta=planner.delta, keep_out_margin=planner.keep_out_margin)
    from .horizon import RecedingHorizonPlanner

    if isinstance(planner, RecedingHorizonPlanner):
        return type(planner)(
            scenario,
            horizon=planner.horizon,
            gradient=planner.myopic.gradient,
            min_separation=planner.min_separation,
            hard_threats=planner.hard_threats,
            warm_start=planner.warm_start,
            blocks=planner.blocks,
            terminal_steps=planner.terminal_steps,
            ipopt_options=dict(planner._ipopt_items),
        )
    raise TypeError(f"cannot rebuild a {type(planner).__name__} for the remaining UAVs")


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


def _plan_step(planner, mode: str, P, H, S, team_sensors, priors):
    """One planning call; in horizon mode a solver that raises falls back to the myopic step."""
    try:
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


# --------------------------------------------------------------------------------------------
# the loop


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
    The scenario's ``events`` are injected as they fall due (:mod:`planner.events`,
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
    from .scenario import Scenario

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
    rng, event_seed = _generators(seed)
    teams = scenario.teams
    noise = scenario.noise
    estimators = [HybridMLE(noise, team.initial_guess, loss=loss, loss_scale=loss_scale) for team in teams]
    lay = layout_of(scenario)
    if planner is None:
        if mode == "myopic":
            planner = MyopicPlanner(scenario, gradient=gradient)
        else:
            from .horizon import RecedingHorizonPlanner

            planner = RecedingHorizonPlanner(scenario, horizon=horizon, gradient=gradient)
    else:
        _check_planner(planner, lay)
    U, N = lay.n_uavs, lay.n_teams
    noise_vec = lay.noise_vector
    cumulative = scenario.information == "cumulative"
    horizon_mode = mode == "horizon"
    schedule = _Schedule(scenario.events, U)
    event_rng = None
    if schedule.gps:
        event_rng = np.random.default_rng(event_seed)

    positions = np.zeros((steps + 1, U, 2))
    headings = np.zeros((steps + 1, U))
    sensors_out = np.empty((steps + 1, U), dtype="<U4")
    estimates = np.zeros((steps + 1, N, 2))
    area = np.zeros((steps + 1, N))
    crlb = np.zeros((steps + 1, N))
    inst_area = np.zeros((steps + 1, N))
    inst_crlb = np.zeros((steps + 1, N))
    sq_err = np.zeros((steps + 1, N))
    est_ok = np.zeros((steps + 1, N), dtype=bool)
    plan_time = np.zeros(steps)
    keep_out = np.zeros((steps, U), dtype=bool)
    singular = np.zeros((steps, N), dtype=bool)
    status = np.full(steps, "", dtype=object)
    iterations = np.zeros(steps, dtype=int)
    solver_time = np.zeros(steps)
    fallback = np.zeros(steps, dtype=bool)
    active_out = np.ones((steps + 1, U), dtype=bool)
    measured_out = np.zeros((steps + 1, U), dtype=bool)
    localize_out = np.ones((steps + 1, N), dtype=bool)

    P = np.array(scenario.uav_positions, dtype=float)  # the truth
    H = np.array(scenario.uav_headings, dtype=float)
    emitters = np.array([team.emitter for team in teams], dtype=float)
    estimate = np.array([team.initial_guess for team in teams], dtype=float)
    info_true = np.zeros((N, 2, 2))
    info_est = np.zeros((N, 2, 2))
    states = [
        _TeamState(
            uavs=np.arange(sl.start, sl.stop),
            dynamic=team.is_dynamic,
            kinds=None if team.is_dynamic else tuple(team.sensors),
            combos=permissible_combinations(sl.stop - sl.start) if team.is_dynamic else None,
        )
        for team, sl in zip(teams, lay.slices)
    ]
    team_kinds: list[tuple[str, ...]] = [() for _ in teams]
    # Row 0 of the allocation before any is made; later rows start as a copy of the one
    # before, so a lost UAV keeps the kind it last had.
    sensors_out[0] = np.concatenate([state.kinds if state.kinds is not None else state.combos[0] for state in states])
    template = planner
    active = np.ones(U, dtype=bool)
    plan_teams, plan_uavs = np.arange(N), np.arange(U)
    full_plan = True  # the planner plans every UAV (no UAV lost yet)
    held_steps = 0
    event_log: list[dict] = []
    t_start = time.perf_counter()

    for k in range(steps + 1):
        # ---- faults that fall due now
        sigma_gps = schedule.gps_sigma(k) if event_rng is not None else None
        if sigma_gps is None:
            P_rep = P
        else:
            P_rep = P + sigma_gps[:, None] * event_rng.standard_normal((U, 2))
        if k in schedule.lost:
            for u in schedule.lost[k]:
                i = int(lay.team_of_uav[u])
                active[u] = False
                message = _lose(states[i], u, P_rep, estimate[i], noise, info_est[i] if cumulative else None)
                log.warning("step %d: %s", k, message)
                event_log.append({"step": k, "message": message})
            reduced, plan_teams, plan_uavs = _reduced(scenario, states, lay)
            planner = None if reduced is None else _planner_like(template, reduced)
            full_plan = False
        dropped = schedule.dropped(k) if schedule.dropouts else {}
        outliers = schedule.outliers.get(k, ())

        # ---- measure, allocate, estimate
        if k:
            sensors_out[k] = sensors_out[k - 1]
        for i, state in enumerate(states):
            localize_out[k, i] = state.can_localize
            if not state.can_localize:
                est_ok[k, i] = est_ok[k - 1, i] if k else False
                inst_area[k, i] = inst_crlb[k, i] = math.inf
                area[k, i], crlb[k, i] = _info_stats(info_true[i])
                continue
            uavs = state.uavs
            P_team = P[uavs]
            P_seen = P_team if P_rep is P else P_rep[uavs]
            if state.dynamic:
                combos = state.combos
                if dropped:
                    allowed = tuple(
                        c for c in combos
                        if all(not dropped.get(int(u)) or c[j] not in dropped[int(u)] for j, u in enumerate(uavs))
                    )
                    combos = allowed or combos
                # The horizon mode maximises the information gathered so far plus the next: so
                # does its allocation (eq. 21 on the cumulative information).
                prior = info_est[i] if (cumulative or horizon_mode) else None
                dets = allocation_dets(P_seen, estimate[i], noise, combos, prior)
                kinds = combos[int(np.argmax(np.where(np.isfinite(dets), dets, -np.inf)))]
            else:
                kinds = state.kinds
            team_kinds[i] = kinds
            sensors_out[k, uavs] = kinds
            # Who measures: no dropout of the UAV's kind, and a defined bearing (not on the
            # emitter, nor on the estimate where the estimator evaluates the noise).
            usable = (np.hypot(*(P_team - emitters[i]).T) >= MIN_RANGE) & (np.hypot(*(P_seen - estimate[i]).T) >= MIN_RANGE)
            if dropped:
                for j, u in enumerate(uavs):
                    if int(u) in dropped and (dropped[int(u)] is None or kinds[j] in dropped[int(u)]):
                        usable[j] = False
            if usable.all():
                eff, eff_kinds, P_eff, P_eff_seen = None, kinds, P_team, P_seen
            else:
                eff = _effective(kinds, usable)
                eff_kinds = tuple(kinds[j] for j in eff)
                P_eff, P_eff_seen = P_team[eff], P_seen[eff]
            F = None
            if eff_kinds and measurement_size(eff_kinds) > 0:
                values, cov, _ = build_measurement_model(eff_kinds)(P_eff, emitters[i], noise_vec)
                values = np.array(values).ravel()
                try:
                    chol = np.linalg.cholesky(np.array(cov))
                except np.linalg.LinAlgError:
                    chol = None
                    log.warning("step %d: team %d's noise covariance is not positive definite; no measurement", k, i)
                if chol is not None:
                    z = values + chol @ rng.standard_normal(values.shape[0])
                    members = uavs if eff is None else uavs[eff]
                    for u, sigmas in outliers:
                        hit = np.flatnonzero(members == u)
                        if hit.size:
                            z = z + _outlier_offset(eff_kinds, P_eff, emitters[i], noise_vec, int(hit[0]), sigmas)
                    mask = np.array([kd in ANGLE_KINDS for kd in value_kinds(eff_kinds)])
                    z[mask] = wrap_angle(z[mask])
                    if np.all(np.isfinite(z)):
                        estimators[i].add(Measurement(P_eff_seen, eff_kinds, z))
                        est = estimators[i].update()
                        if np.all(np.isfinite(est.position)):
                            estimate[i] = est.position
                            est_ok[k, i] = est.success
                            info_est[i] = _information_from(est.covariance)
                        F = np.array(build_fim(eff_kinds)(P_eff, emitters[i], noise_vec))
                        measured_out[k, members] = True
            if F is None:
                est_ok[k, i] = est_ok[k - 1, i] if k else False
                inst_area[k, i] = inst_crlb[k, i] = math.inf
            else:
                info_true[i] += F
                inst_area[k, i], inst_crlb[k, i] = _info_stats(F)
            area[k, i], crlb[k, i] = _info_stats(info_true[i])
        positions[k] = P
        headings[k] = H
        estimates[k] = estimate
        sq_err[k] = np.sum((estimate - emitters) ** 2, axis=1)
        active_out[k] = active

        # ---- plan and move
        if k < steps:
            new_P, new_H = P.copy(), H.copy()
            t0 = time.perf_counter()
            if planner is not None:
                # The horizon objective always counts the information gathered so far.
                priors = info_est if (cumulative or mode == "horizon") else np.zeros((N, 2, 2))
                if full_plan:
                    args = (P_rep, H, estimate.copy(), tuple(team_kinds), priors.copy())
                else:
                    args = (P_rep[plan_uavs], H[plan_uavs], estimate[plan_teams], tuple(team_kinds[i] for i in plan_teams), priors[plan_teams])
                plan = _plan_step(planner, mode, *args)
                step_P, step_H = plan.positions, plan.headings
                bad = ~(np.all(np.isfinite(step_P), axis=1) & np.isfinite(step_H))
                if bad.any():
                    # No usable plan for these UAVs: hold their headings for this step.
                    held_steps += int(bad.sum())
                    log.warning("step %d: non-finite plan for UAVs %s; holding their headings", k, plan_uavs[bad].tolist())
                    step_H = np.where(bad, args[1], step_H)
                    step_P = np.where(bad[:, None], args[0] + lay.step_length * np.stack([np.cos(step_H), np.sin(step_H)], axis=1), step_P)
                if sigma_gps is not None:
                    # Each UAV flies the commanded displacement from where it truly is.
                    noisy = sigma_gps[plan_uavs] > 0
                    step_P = np.where(noisy[:, None], P[plan_uavs] + (step_P - P_rep[plan_uavs]), step_P)
                new_P[plan_uavs] = step_P
                new_H[plan_uavs] = step_H
                keep_out[k, plan_uavs] = plan.keep_out_active
                singular[k, plan_teams] = plan.singular
                status[k] = getattr(plan, "status", "")
                iterations[k] = getattr(plan, "iterations", 0)
                solver_time[k] = getattr(plan, "solver_time", 0.0)
                fallback[k] = getattr(plan, "fallback", False)
            for i, state in enumerate(states):
                if state.can_localize or not state.uavs.size:
                    singular[k, i] = singular[k, i] or not state.can_localize
                    continue
                # A team that cannot localize loiters: its UAVs turn at the limit, outside
                # the keep-out circle of the estimate they hold.
                singular[k, i] = True
                u = state.uavs
                moved, turned, constrained = keep_out_step(
                    P_rep[u], H[u], H[u] + lay.max_turn, np.tile(estimate[i], (u.size, 1)),
                    np.full(u.size, lay.hard_radii[i]), step_length=lay.step_length, max_turn=lay.max_turn,
                    margin=lay.step_length,
                )
                new_P[u] = P[u] + (moved - P_rep[u])
                new_H[u] = turned
                keep_out[k, u] = constrained
            plan_time[k] = getattr(plan, "solve_time", 0.0) if planner is not None else time.perf_counter() - t0
            P, H = new_P, new_H
        if progress is not None:
            progress(k, steps)

    metadata = {
        "mode": mode,
        "seed": seed if isinstance(seed, (int, np.integer)) else None,
        "steps": steps,
        "gradient": gradient,
        "horizon": getattr(planner, "horizon", horizon) if mode == "horizon" else None,
        "information": scenario.information,
        "loss": loss,
        "events": [event_to_dict(e) for e in scenario.events],
        "event_log": event_log,
        "held_steps": held_steps,
        "wall_time": time.perf_counter() - t_start,
    }
    return SimulationResult(
        positions=positions,
        headings=headings,
        sensors=sensors_out.astype(str),
        estimates=estimates,
        area_1sigma=area,
        squared_error=sq_err,
        crlb_trace=crlb,
        instant_area_1sigma=inst_area,
        instant_crlb_trace=inst_crlb,
        estimator_success=est_ok,
        planning_time=plan_time,
        keep_out_active=keep_out,
        singular=singular,
        solver_status=status.astype(str),
        solver_iterations=iterations,
        solver_time=solver_time,
        fallback=fallback,
        active=active_out,
        measured=measured_out,
        can_localize=localize_out,
        team_of_uav=lay.team_of_uav.copy(),
        emitters=emitters,
        metadata=metadata,
        scenario=scenario,
    )
