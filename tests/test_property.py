"""Property-based tests (hypothesis): random arrays, random scenarios and mutated TOML files.

Whatever is thrown at the public functions and the scenario loader, the only exceptions are
``ValueError`` and ``TypeError``, with a message that names the argument or field (and, from
a file, the file); whatever is accepted gives finite numbers. Runs are derandomized (the
same examples every time) and bounded, so this file takes a few tens of seconds.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays

from models import Measurement, NoiseModel, hybrid_fim, log_objective, log_objective_gradient, measure, predict
from planner import (
    HybridMLE,
    MyopicPlanner,
    Scenario,
    ScenarioError,
    Team,
    Threat,
    allocate,
    dump_scenario_toml,
    fisher_information,
    hybrid_mle,
    load_scenario,
    permissible_combinations,
    scenario_from_dict,
    scenario_to_dict,
    simulate,
)
from planner.events import GpsNoise, MeasurementOutlier, SensorDropout, UavLost, event_from_dict

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "scenarios" / "fig1e_mixed.toml"
KINDS = ("AOA", "TDOA", "SC")

FAST = settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(autouse=True)
def _quiet():
    # The estimator logs a warning per failed solve; random input fails often.
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


# ---- strategies

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
junk = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 3),
    any_float,
    st.complex_numbers(max_magnitude=1e3),
    st.text(max_size=4),
    st.lists(st.one_of(any_float, st.text(max_size=2), st.none()), max_size=4),
    st.lists(st.lists(any_float, min_size=0, max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    arrays(np.float64, array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4), elements=any_float),
)


def coordinates(scale: float = 1e6):
    return st.floats(-scale, scale, allow_nan=False, allow_infinity=False, width=64)


def points(n: int | None = None):
    rows = st.integers(1, 4) if n is None else st.just(n)
    return rows.flatmap(lambda k: arrays(np.float64, (k, 2), elements=coordinates()))


point = arrays(np.float64, (2,), elements=coordinates())
log_sigma = st.floats(-12, -1).map(lambda e: 10.0**e)
noises = st.builds(NoiseModel, sigma_aoa=log_sigma, sigma_tdoa=log_sigma, sigma_sc=log_sigma, gamma=st.floats(0.0, 1.99), scan_rate=st.floats(0.1, 10.0))


def sensors_for(k: int):
    return st.tuples(*[st.sampled_from(KINDS)] * k)


def maybe(valid, bad=junk):
    """Mostly valid values, sometimes junk."""
    return st.one_of(valid, valid, bad)


# Junk that the functions with a known validation gap (test_known_validation_gaps below)
# already refuse properly: numeric arrays of any shape and content, and lists of junk.
numeric_junk = st.one_of(
    arrays(np.float64, array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4), elements=any_float),
    st.lists(any_float, max_size=4),
)
list_junk = st.lists(junk, max_size=3)


def assert_refusal(exc: BaseException, names) -> None:
    """A refusal is a ValueError or TypeError whose message names one of ``names``."""
    assert isinstance(exc, (ValueError, TypeError)), f"{type(exc).__name__}: {exc}"
    assert not isinstance(exc, np.linalg.LinAlgError), f"a bare LinAlgError leaked: {exc}"
    message = str(exc)
    assert message.strip(), f"{type(exc).__name__} without a message"
    assert any(name in message for name in names), f"message names none of {names}: {message!r}"


def call(fn, names, *args, **kwargs):
    """``fn(*args, **kwargs)``, or None if it refused properly."""
    try:
        return fn(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - the test is about which exceptions escape
        assert_refusal(exc, names)
        return None


def assert_finite(*values) -> None:
    for value in values:
        assert np.all(np.isfinite(np.asarray(value, dtype=float))), value


# ---- random arrays at the models functions

MODEL_NAMES = ("uav_positions", "sensors", "emitter", "noise", "beta", "threats", "other_uavs", "clearance", "fim_prior", "rng")


@FAST
@given(
    data=st.data(),
    P=maybe(points()),
    s=maybe(point),
    noise=maybe(noises),
)
def test_models_functions_refuse_or_return_finite(data, P, s, noise):
    k = len(P) if isinstance(P, np.ndarray) and P.ndim == 2 else 3
    sensors = data.draw(maybe(sensors_for(max(k, 1))), label="sensors")
    F = call(hybrid_fim, MODEL_NAMES, P, sensors, s, noise)
    if F is not None:
        assert F.shape == (2, 2)
        assert not np.any(np.isnan(F))
    out = call(predict, MODEL_NAMES, P, sensors, s, noise)
    if out is not None:
        assert not any(np.any(np.isnan(a)) for a in out)
    m = call(measure, MODEL_NAMES, P, sensors, s, noise, np.random.default_rng(0))
    if m is not None:
        assert_finite(m.values)
    beta = data.draw(maybe(st.floats(0.0, 10.0)), label="beta")
    threats = data.draw(maybe(st.lists(st.tuples(point, st.floats(1.0, 1e4)), max_size=2), list_junk), label="threats")
    prior = data.draw(st.one_of(st.none(), st.just(np.eye(2) * 1e-6), junk), label="fim_prior")
    kwargs = dict(beta=beta, threats=threats, clearance=20.0, fim_prior=prior)
    value = call(log_objective, MODEL_NAMES, P, sensors, s, noise, **kwargs)
    if value is not None:
        assert not math.isnan(value) and value < math.inf
    grad = call(log_objective_gradient, MODEL_NAMES, P, sensors, s, noise, **kwargs)
    if grad is not None:
        assert_finite(grad)


@FAST
@given(
    sigma_aoa=maybe(log_sigma),
    sigma_tdoa=maybe(log_sigma),
    sigma_sc=maybe(log_sigma),
    gamma=maybe(st.floats(-1.0, 3.0)),
    scan_rate=maybe(st.floats(-1.0, 10.0)),
)
def test_noise_model_refuses_or_holds_finite_positive_numbers(sigma_aoa, sigma_tdoa, sigma_sc, gamma, scan_rate):
    names = ("sigma_aoa", "sigma_tdoa", "sigma_sc", "gamma", "scan_rate")
    n = call(NoiseModel, names, sigma_aoa=sigma_aoa, sigma_tdoa=sigma_tdoa, sigma_sc=sigma_sc, gamma=gamma, scan_rate=scan_rate)
    if n is not None:
        v = n.as_vector()
        assert_finite(v)
        assert np.all(v[[0, 1, 2, 4]] > 0) and 0 <= n.gamma < 2


@FAST
@given(P=maybe(points()), s=maybe(point), noise=maybe(noises), combos=st.one_of(st.none(), list_junk, st.lists(st.lists(st.sampled_from(KINDS), max_size=4), max_size=3)), prior=st.one_of(st.none(), junk))
def test_allocate_refuses_or_picks_a_combination(P, s, noise, combos, prior):
    names = ("uav_positions", "emitter", "noise", "combinations", "fim_prior", "n_uavs", "sensors")
    assume(not (isinstance(P, np.ndarray) and P.shape == (1, 2)))  # a known gap: see below
    chosen = call(allocate, names, P, s, noise, combos, fim_prior=prior)
    if chosen is not None:
        assert len(chosen) == len(P) and set(chosen) <= set(KINDS)


@FAST
@given(n=st.one_of(st.integers(-3, 6).filter(lambda n: n != 1), st.none(), st.floats(allow_nan=True), st.text(max_size=3)))
def test_permissible_combinations_refuses_or_lists_combinations(n):
    combos = call(permissible_combinations, ("n_uavs",), n)
    if combos is not None:
        assert combos and all(len(c) == n for c in combos)


# ---- random arrays at the estimator

EST_NAMES = ("measurements", "measurement", "initial_guess", "noise", "covariance_at", "loss", "loss_scale", "max_iter", "xtol", "rtol", "values", "uav_positions", "sensors", "emitter")


@st.composite
def measurement_records(draw):
    k = draw(st.integers(1, 4))
    P = draw(points(k))
    kinds = draw(sensors_for(k))
    values = draw(st.one_of(arrays(np.float64, (draw(st.integers(0, 4)),), elements=coordinates(10.0)), numeric_junk))
    return call(Measurement, EST_NAMES, P, kinds, values)


@SLOW
@given(
    records=st.lists(measurement_records(), max_size=4),
    guess=maybe(point),
    noise=maybe(noises),
    loss=st.one_of(st.sampled_from(["l2", "huber", "cauchy"]), junk),
    covariance_at=st.one_of(st.none(), point, junk),
    extra=st.one_of(st.none(), junk),
)
def test_estimator_refuses_or_returns_a_finite_estimate(records, guess, noise, loss, covariance_at, extra):
    records = [r for r in records if r is not None] + ([extra] if extra is not None else [])
    est = call(hybrid_mle, EST_NAMES, records, guess, noise, loss=loss, covariance_at=covariance_at, max_iter=20)
    if est is not None:
        assert_finite(est.position)
        assert not np.any(np.isnan(est.covariance))
        if not est.success:
            np.testing.assert_array_equal(est.position, np.asarray(guess, dtype=float))
    F = call(fisher_information, EST_NAMES, records, guess, noise, covariance_at=covariance_at)
    if F is not None:
        assert not np.any(np.isnan(F))
    mle = call(HybridMLE, EST_NAMES, noise, guess, loss=loss)
    if mle is not None:
        previous = mle.position
        for r in records:
            if call(mle.add, EST_NAMES, r, covariance_at) is None:
                continue
            e = mle.update()
            assert_finite(e.position)
            if not e.success:
                np.testing.assert_array_equal(e.position, previous)
            previous = mle.position


# ---- random arrays at a planner

PLAN_NAMES = ("uav_positions", "uav_headings", "emitter_estimates", "sensors", "fim_prior")


@pytest.fixture(scope="module")
def small_planner():
    team = Team(emitter=[0, 0], initial_guess=[500, 500], uav_positions=[[2e4, 0], [2e4, 3e3], [2.2e4, 1e3]], sensors=("AOA",) * 3, beta=5, hard_radius=5e3)
    scenario = Scenario(teams=(team,), threats=(Threat([1e4, 1e4], 500.0),), noise=NoiseModel(1e-5, 1e-3, 1e-7))
    return MyopicPlanner(scenario)


@FAST
@given(
    P=maybe(points(3)),
    H=maybe(arrays(np.float64, (3,), elements=st.floats(-10, 10)), numeric_junk),
    S=maybe(arrays(np.float64, (1, 2), elements=coordinates())),
    sensors=maybe(st.lists(st.sampled_from(KINDS), min_size=3, max_size=3), st.lists(st.one_of(st.sampled_from(KINDS), junk), max_size=4)),
    prior=st.one_of(st.none(), st.just(np.zeros((1, 2, 2))), numeric_junk),
)
def test_planner_refuses_or_returns_finite_waypoints(small_planner, P, H, S, sensors, prior):
    plan = call(small_planner.plan, PLAN_NAMES, P, H, S, sensors, prior)
    if plan is not None:
        assert_finite(plan.positions, plan.headings)
        steps = np.hypot(*(plan.positions - np.asarray(P, dtype=float)).T)
        np.testing.assert_allclose(steps, small_planner.layout.step_length, rtol=1e-9)


# ---- random scenarios: built, simulated a few steps, written and read back

TEAM_NAMES = ("emitter", "initial_guess", "uav_positions", "sensors", "beta", "hard_radius", "uav_headings", "name")
SCENARIO_NAMES = ("teams", "threats", "noise", "speed", "dt", "turn_rate_deg", "clearance", "information", "name", "description", "events", "uav_positions", "center", "kappa")


@st.composite
def teams(draw, offset: float):
    k = draw(st.integers(1, 4))
    emitter = np.array([offset, 0.0])
    distance = draw(st.floats(1.0, 1e6))
    angles = np.sort(draw(arrays(np.float64, (k,), elements=st.floats(0, 2 * math.pi), unique=True)))
    uavs = emitter + distance * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    if draw(st.booleans()):
        uavs[:, 1] = draw(st.floats(-10.0, 10.0))  # a line through (near) the emitter: collinear UAVs
    guess = emitter + draw(arrays(np.float64, (2,), elements=st.floats(-0.5, 0.5))) * distance
    sensors = draw(st.one_of(st.just("dynamic"), sensors_for(k)))
    hard = draw(st.floats(0.001, 0.9)) * distance
    return call(
        Team, TEAM_NAMES,
        emitter=emitter, initial_guess=guess, uav_positions=uavs, sensors=sensors,
        beta=draw(st.floats(0.0, 10.0)), hard_radius=hard,
    )


@st.composite
def scenarios(draw):
    made = [draw(teams(offset=3e6 * i)) for i in range(draw(st.integers(1, 2)))]
    made = [t for t in made if t is not None]
    assume(made)
    U = sum(t.n_uavs for t in made)
    uav = st.integers(0, U - 1)
    step = st.integers(0, 6)
    events = draw(
        st.lists(
            st.one_of(
                st.builds(UavLost, step=step, uav=uav),
                st.builds(SensorDropout, uav=uav, start=st.integers(0, 3), stop=st.one_of(st.none(), st.integers(4, 8)), kind=st.one_of(st.none(), st.sampled_from(KINDS))),
                st.builds(MeasurementOutlier, step=step, uav=uav, sigmas=st.floats(-200, 200)),
                st.builds(GpsNoise, sigma=st.floats(0, 100), start=st.integers(0, 3), uav=st.one_of(st.none(), uav)),
            ),
            max_size=3,
        )
    )
    return call(
        Scenario, SCENARIO_NAMES,
        teams=tuple(made), threats=(), noise=draw(noises), speed=draw(st.floats(1.0, 300.0)), dt=draw(st.floats(0.1, 5.0)),
        turn_rate_deg=draw(st.floats(0.5, 30.0)), information=draw(st.sampled_from(["instantaneous", "cumulative"])), events=tuple(events),
    )


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenario=scenarios(), loss=st.sampled_from(["l2", "huber"]))
def test_random_scenarios_fly_without_nan_and_round_trip(scenario, loss):
    assume(scenario is not None)
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario
    r = simulate(scenario, steps=6, seed=1, loss=loss)
    assert_finite(r.positions, r.headings, r.estimates, r.squared_error)
    assert not np.any(np.isnan(r.area_1sigma)) and not np.any(np.isnan(r.crlb_trace))
    moved = np.hypot(*np.diff(r.positions, axis=0).transpose(2, 0, 1))
    # Every UAV flies exactly one step length a step, except a lost one, which stays put.
    lost = ~r.active[:-1]
    np.testing.assert_allclose(moved[~lost], scenario.step_length, rtol=1e-6)
    assert np.all(moved[lost] == 0)


# ---- the loader: random dictionaries and mutated files

@SLOW
@given(
    d=st.recursive(
        st.one_of(st.none(), st.booleans(), st.integers(-5, 5), any_float, st.text(max_size=6)),
        lambda children: st.one_of(st.lists(children, max_size=3), st.dictionaries(st.sampled_from(["teams", "noise", "threats", "events", "speed", "sensors", "type", "uav", "step", "sigma_aoa", "emitter", "x"]), children, max_size=4)),
        max_leaves=12,
    )
)
def test_scenario_from_dict_refuses_junk_with_a_located_message(d):
    try:
        scenario_from_dict(d, source="junk.toml")
    except (ValueError, TypeError) as exc:
        assert isinstance(exc, ScenarioError), f"{type(exc).__name__} escaped the loader: {exc}"
        assert str(exc).startswith("junk.toml"), str(exc)


BASE_TEXT = EXAMPLE.read_text(encoding="utf-8") + '\n[[events]]\ntype = "uav_lost"\nstep = 30\nuav = 4\n\n[[events]]\ntype = "sensor_dropout"\nuav = 1\nstart = 3\nstop = 9\nkind = "SC"\n'
BASE_LINES = BASE_TEXT.splitlines()
TOKENS = ["-1", "0", "1e400", "nan", "inf", '"x"', "true", "[1, 2]", "[[1, 2], [1, 2]]", '["AOA"]', '"dynamic"', "{a = 1}", "1979-05-27", "3.5", "-0.0", "[", '"', "=", "]]"]


@st.composite
def mutated_texts(draw):
    lines = list(BASE_LINES)
    for _ in range(draw(st.integers(1, 3))):
        j = draw(st.integers(0, len(lines) - 1))
        what = draw(st.sampled_from(["delete", "duplicate", "value", "key", "truncate", "insert"]))
        line = lines[j]
        if what == "delete":
            del lines[j]
        elif what == "duplicate":
            lines.insert(j, line)
        elif what == "value" and "=" in line:
            lines[j] = line.split("=", 1)[0] + "= " + draw(st.sampled_from(TOKENS))
        elif what == "key" and "=" in line:
            lines[j] = draw(st.sampled_from(["hard_radus", "uav_positions_km", "sigma", "type", "stop", "events", "kind"])) + " =" + line.split("=", 1)[1]
        elif what == "truncate":
            lines[j] = line[: draw(st.integers(0, len(line)))]
        else:
            lines.insert(j, draw(st.sampled_from(["[[events]]", "[noise]", "[[teams]]", 'type = "gps_noise"', "x = 1", "[horizon]"])))
        if not lines:
            lines = [""]
    return "\n".join(lines) + "\n"


@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(text=mutated_texts())
def test_mutated_files_load_or_are_refused_naming_file_and_line(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("mut") / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    try:
        scenario = load_scenario(path)
    except (ValueError, TypeError) as exc:
        assert isinstance(exc, ScenarioError), f"{type(exc).__name__} escaped the loader: {exc}"
        message = str(exc)
        assert message.startswith(str(path)), message
        if exc.line is not None:
            assert f", line {exc.line}:" in message and 1 <= exc.line <= len(text.splitlines()) + 1
        if exc.field is not None:
            assert exc.field.split("[")[0].split(".")[0] in message or exc.field in message, message
        return
    # Accepted: it is a valid scenario that writes and reads back exactly.
    assert scenario_from_dict(scenario_to_dict(scenario)) == scenario
    again = tmp_path_factory.mktemp("again") / "s.toml"
    again.write_text(dump_scenario_toml(scenario), encoding="utf-8")
    assert load_scenario(again) == scenario


@FAST
@given(d=st.one_of(junk, st.dictionaries(st.sampled_from(["type", "step", "uav", "start", "stop", "kind", "sigma", "sigmas", "zz"]), st.one_of(junk, st.integers(-2, 9), st.sampled_from(["uav_lost", "gps_noise", "sensor_dropout", "measurement_outlier", "SC"])), max_size=5)))
def test_events_refuse_junk_naming_the_field(d):
    names = ("type", "step", "uav", "start", "stop", "kind", "sigma", "sigmas", "event", "field")
    event = call(event_from_dict, names, d)
    if event is not None:
        assert event_from_dict({"type": event.type, **{k: v for k, v in vars(event).items() if v is not None}}) == event


# ---- known gaps: functions outside this change whose refusals do not name the argument yet.
# Inputs that once slipped through with an unnamed or foreign exception; each now names its argument.

def _myopic_planner():
    team = Team(emitter=[0, 0], initial_guess=[500, 500], uav_positions=[[2e4, 0], [2e4, 3e3], [2.2e4, 1e3]], sensors=("AOA",) * 3, beta=5, hard_radius=5e3)
    return MyopicPlanner(Scenario(teams=(team,), threats=(), noise=NoiseModel(1e-5, 1e-3, 1e-7)))


_P3 = [[2e4, 0], [2e4, 3e3], [2.2e4, 1e3]]
_NOISE = NoiseModel(1e-5, 1e-3, 1e-7)
VALIDATION_CASES = [
    ("values", lambda: Measurement(_P3, ("AOA",) * 3, "x"), "models/measure.py Measurement: convert values in try/except naming 'values'"),
    ("x", lambda: __import__("models").wrap_angle(None), "models/measure.py wrap_angle: returns NaN for None; convert x with a check naming 'x'"),
    ("threats", lambda: log_objective(_P3, ("AOA",) * 3, [0, 0], _NOISE, threats=None), "models/objective.py as_threats: refuse a non-iterable naming 'threats'"),
    ("n_uavs", lambda: permissible_combinations([3]), "planner/allocation.py: check n_uavs (int, not bool) before the lru_cache"),
    ("n_uavs", lambda: permissible_combinations(True), "planner/allocation.py: refuse bool n_uavs"),
    ("n_uavs", lambda: permissible_combinations(1), "planner/allocation.py: name n_uavs when no combination exists (a team of 1)"),
    ("uav_positions", lambda: allocate([[1.0, 2.0]], [0, 0], _NOISE), "planner/allocation.py allocate: name uav_positions for a 1-UAV team"),
    ("combinations", lambda: allocate(_P3, [0, 0], _NOISE, combinations=3), "planner/allocation.py allocate: refuse non-iterable combinations by name"),
    ("uav_headings", lambda: _myopic_planner().plan(_P3, "abc", [[0, 0]], ["AOA"] * 3), "planner/_structure.py check_plan_inputs: convert uav_headings in try/except"),
    ("sensors", lambda: _myopic_planner().plan(_P3, [0, 0, 0], [[0, 0]], None), "planner/_structure.py check_plan_inputs: refuse non-sequence sensors by name"),
    ("fim_prior", lambda: _myopic_planner().plan(_P3, [0, 0, 0], [[0, 0]], ["AOA"] * 3, "x"), "planner/_structure.py check_plan_inputs: convert fim_prior in try/except"),
    ("scenario", lambda: MyopicPlanner("scenario.toml"), "planner/_structure.py layout_of (or MyopicPlanner): TypeError naming scenario for a non-Scenario"),
    ("keep_out_margin", lambda: MyopicPlanner(_myopic_planner().scenario, keep_out_margin="x"), "planner/myopic.py: validate keep_out_margin with as_float"),
    ("gradient", lambda: MyopicPlanner(_myopic_planner().scenario, gradient=np.array(["a", "b"])), "planner/myopic.py: isinstance(gradient, str) before 'in GRADIENTS'"),
]


@pytest.mark.parametrize(
    "name, bad_call",
    [pytest.param(name, fn, id=f"{name}-{i}") for i, (name, fn, _) in enumerate(VALIDATION_CASES)],
)
def test_former_validation_gaps_name_the_argument(name, bad_call):
    with pytest.raises((ValueError, TypeError), match=name):
        bad_call()
