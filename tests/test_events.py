"""Fault injection: the event classes, ``[[events]]`` in scenario files, and what a run does with each.

Every test asserts behaviour: a lost UAV stops measuring and stays put while its team goes
on (re-allocating, switching combination, or reporting that it cannot localize), a sensor
dropout removes exactly those measurements, a 100-sigma outlier moves a robust estimate by
less than a stated bound, GPS noise reaches the planner and the estimator while the UAVs fly
exactly.
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest

from helpers import close_scenario
from models import NoiseModel
from planner import Scenario, dump_scenario_toml, load_scenario, scenario_from_dict, scenario_to_dict, simulate
from planner.events import EVENT_TYPES, GpsNoise, MeasurementOutlier, SensorDropout, UavLost, event_from_dict, event_to_dict
from planner.scenario import ScenarioError, ScenarioTypeError
from planner.closed_loop.faults import outlier_offset as _outlier_offset


@pytest.fixture(autouse=True)
def _quiet():
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def three_aoa(**changes):
    """One team of three AOA UAVs 7 km from the emitter."""
    return close_scenario(("AOA", "AOA", "AOA"), **changes)


def step_lengths(r):
    return np.hypot(*np.diff(r.positions, axis=0).transpose(2, 0, 1))  # (steps, U)


def turns(r):
    d = np.diff(r.headings, axis=0)
    return np.abs(np.angle(np.exp(1j * d)))


# ------------------------------------------------------------------------------------------
# the event classes


@pytest.mark.parametrize(
    "make, exc, match",
    [
        (lambda: UavLost(step=-1, uav=0), ValueError, r"step must be a whole number >= 0, got -1"),
        (lambda: UavLost(step=2.0, uav=0), TypeError, r"step must be a whole number >= 0, got float 2.0"),
        (lambda: UavLost(step=True, uav=0), TypeError, r"step must be a whole number"),
        (lambda: UavLost(step=1, uav="0"), TypeError, r"uav must be a whole number"),
        (lambda: SensorDropout(uav=0, start=5, stop=5), ValueError, r"stop must be > start = 5"),
        (lambda: SensorDropout(uav=0, start=-2), ValueError, r"start must be a whole number >= 0"),
        (lambda: SensorDropout(uav=0, kind="RADAR"), ValueError, r"kind must be one of \('AOA', 'TDOA', 'SC'\) or None"),
        (lambda: SensorDropout(uav=0, kind=3), ValueError, r"kind must be one of"),
        (lambda: MeasurementOutlier(step=1, uav=0, sigmas=math.nan), ValueError, r"sigmas must be finite"),
        (lambda: MeasurementOutlier(step=1, uav=0, sigmas="big"), TypeError, r"sigmas must be a real number"),
        (lambda: GpsNoise(sigma=-1.0), ValueError, r"sigma must be >= 0, got -1.0"),
        (lambda: GpsNoise(sigma=math.inf), ValueError, r"sigma must be finite"),
        (lambda: GpsNoise(sigma=1.0, uav=-1), ValueError, r"uav must be a whole number >= 0"),
        (lambda: GpsNoise(sigma=1.0, start=3, stop=2), ValueError, r"stop must be > start = 3"),
    ],
)
def test_events_refuse_bad_fields_by_name(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_events_are_frozen_normalised_and_round_trip():
    d = SensorDropout(uav=np.int64(2), start=1, stop=4, kind="tdoa")
    assert d.kind == "TDOA" and type(d.uav) is int
    assert d.active_at(1) and d.active_at(3) and not d.active_at(4) and not d.active_at(0)
    assert SensorDropout(uav=0, start=2).active_at(10**9)
    with pytest.raises(AttributeError):
        d.uav = 3
    events = (UavLost(step=3, uav=1), d, MeasurementOutlier(step=7, uav=0), GpsNoise(sigma=2.5, uav=None))
    for e in events:
        assert event_from_dict(event_to_dict(e)) == e and hash(e) == hash(event_from_dict(event_to_dict(e)))
    assert event_to_dict(GpsNoise(sigma=1.0)) == {"type": "gps_noise", "sigma": 1.0, "start": 0}
    assert set(EVENT_TYPES) == {"uav_lost", "sensor_dropout", "measurement_outlier", "gps_noise"}
    with pytest.raises(ValueError, match=r"type must be one of"):
        event_from_dict({"type": "meteor"})
    with pytest.raises(ValueError, match=r"unknown field 'when' for a uav_lost event"):
        event_from_dict({"type": "uav_lost", "step": 1, "uav": 0, "when": 2})
    with pytest.raises(ValueError, match=r"needs the field 'uav'"):
        event_from_dict({"type": "uav_lost", "step": 1})
    with pytest.raises(TypeError, match=r"event must be one of"):
        event_to_dict({"type": "uav_lost"})


# ------------------------------------------------------------------------------------------
# events in a Scenario and in scenario files


def test_scenario_events_field_is_validated():
    s = close_scenario()
    assert s.events == ()
    with pytest.raises(ValueError, match=r"events\[1\]\.uav must name a UAV of the scenario, 0\.\.2 .* got 3"):
        s.replace(events=(UavLost(step=1, uav=0), GpsNoise(sigma=1.0, uav=3)))
    with pytest.raises(ValueError, match=r"events\[1\]\.uav = 0 is lost twice \(also by events\[0\]\)"):
        s.replace(events=[UavLost(step=1, uav=0), UavLost(step=5, uav=0)])
    with pytest.raises(TypeError, match=r"events\[0\] must be one of UavLost, SensorDropout"):
        s.replace(events=({"type": "uav_lost", "step": 1, "uav": 0},))
    with pytest.raises(TypeError, match=r"events must be a sequence of events"):
        s.replace(events=UavLost(step=1, uav=0))
    with pytest.raises(TypeError, match=r"events must be a sequence"):
        s.replace(events="uav_lost")


def test_scenario_with_events_compares_hashes_and_round_trips(tmp_path):
    base = close_scenario()
    events = (UavLost(step=3, uav=1), SensorDropout(uav=0, start=2, stop=9, kind="SC"), MeasurementOutlier(step=4, uav=2, sigmas=-50.0), GpsNoise(sigma=3.0, start=5))
    s = base.replace(events=list(events))
    assert s.events == events and isinstance(s.events, tuple)
    assert s != base and s == base.replace(events=events) and hash(s) == hash(base.replace(events=events))
    assert scenario_from_dict(scenario_to_dict(s)) == s
    assert scenario_from_dict(json.loads(json.dumps(scenario_to_dict(s)))) == s
    path = tmp_path / "s.toml"
    path.write_text(dump_scenario_toml(s), encoding="utf-8")
    assert load_scenario(path) == s
    # Without events nothing changes: no "events" key, the same text as before.
    assert "events" not in scenario_to_dict(base) and "[[events]]" not in dump_scenario_toml(base)
    # Positional construction keeps its meaning (events is the last field).
    assert Scenario(base.teams, base.threats, base.noise, 30.0, 1.0, 5.0, 20.0, "instantaneous", "", "") == base


SCENARIO_TOML = """\
[noise]
sigma_aoa = 1e-6
sigma_tdoa = 0.001
sigma_sc = 1e-7

[[teams]]
emitter = [0, 0]
initial_guess = [1000, -500]
uav_positions = [[30000, 0], [30000, 2000], [31000, 1000]]
sensors = ["AOA", "AOA", "AOA"]
beta = 5
hard_radius = 5000

[[events]]
type = "uav_lost"
step = 40
uav = 2

[[events]]
type = "sensor_dropout"
uav = 0
start = 10
stop = 20
kind = "AOA"

[[events]]
type = "measurement_outlier"
step = 15
uav = 1
sigmas = 100.0

[[events]]
type = "gps_noise"
sigma_km = 0.005
start = 30
"""


def write(tmp_path, text):
    path = tmp_path / "scen.toml"
    path.write_text(text, encoding="utf-8")
    return path


def line_of(text, needle, after=0):
    return next(n for n, line in enumerate(text.splitlines(), start=1) if n > after and needle in line)


def test_events_load_from_toml(tmp_path):
    s = load_scenario(write(tmp_path, SCENARIO_TOML))
    assert s.events == (
        UavLost(step=40, uav=2),
        SensorDropout(uav=0, start=10, stop=20, kind="AOA"),
        MeasurementOutlier(step=15, uav=1, sigmas=100.0),
        GpsNoise(sigma=5.0, start=30),
    )
    inline = SCENARIO_TOML.split("[[events]]")[0].replace(
        "[noise]", 'events = [{type = "uav_lost", step = 3, uav = 1}, {type = "gps_noise", sigma = 2}]\n[noise]'
    )
    assert load_scenario(write(tmp_path, inline)).events == (UavLost(step=3, uav=1), GpsNoise(sigma=2.0))


@pytest.mark.parametrize(
    "old, new, cls, field, match, needle",
    [
        ('type = "uav_lost"', 'type = "uav_lots"', ScenarioError, "events[0].type", r"events\[0\]\.type must be one of .* got 'uav_lots'; did you mean 'uav_lost'\?", "uav_lots"),
        ('type = "uav_lost"', "type = 3", ScenarioTypeError, "events[0].type", r"events\[0\]\.type must be a string, got integer 3", "type = 3"),
        ("step = 40", "step = 40.0", ScenarioTypeError, "events[0].step", r"events\[0\]\.step must be a whole number \(TOML integer\), got float 40.0", "step = 40.0"),
        ("step = 40", "step = -40", ScenarioError, "events[0].step", r"events\[0\]\.step must be a whole number >= 0, got -40", "step = -40"),
        ("uav = 2", "uav = 3", ScenarioError, "events[0].uav", r"events\[0\]\.uav must name a UAV of the scenario, 0\.\.2", "uav = 3"),
        ("uav = 2", "uav_id = 2", ScenarioError, "events[0].uav_id", r"unknown key 'events\[0\]\.uav_id'; did you mean 'uav'\?", "uav_id"),
        ('kind = "AOA"', 'kind = "LIDAR"', ScenarioError, "events[1].kind", r"events\[1\]\.kind must be one of", "LIDAR"),
        ("stop = 20", "stop = 5", ScenarioError, "events[1].stop", r"events\[1\]\.stop must be > start = 10", "stop = 5"),
        ("sigmas = 100.0", 'sigmas = "many"', ScenarioTypeError, "events[2].sigmas", r"events\[2\]\.sigmas must be a number, got string", "many"),
        ("sigma_km = 0.005", "sigma_km = -0.005", ScenarioError, "events[3].sigma_km", r"events\[3\]\.sigma must be >= 0, got -5.0 \(after unit conversion; given as events\[3\]\.sigma_km\)", "sigma_km"),
        ("sigma_km = 0.005", "sigma = 1\nsigma_km = 0.005", ScenarioError, "events[3].sigma_km", r"events\[3\]\.sigma is given twice", "sigma_km"),
    ],
)
def test_bad_events_in_files_name_file_line_and_field(tmp_path, old, new, cls, field, match, needle):
    text = SCENARIO_TOML.replace(old, new, 1)
    path = write(tmp_path, text)
    with pytest.raises(cls, match=match) as info:
        load_scenario(path)
    err = info.value
    assert isinstance(err, (ValueError, TypeError))
    assert err.file == str(path) and err.field == field
    assert err.line == line_of(text, needle)
    assert str(err).startswith(f"{path}, line {err.line}: ")


def test_event_without_type_is_located(tmp_path):
    text = SCENARIO_TOML.replace('type = "sensor_dropout"\n', "")
    with pytest.raises(ScenarioError, match=r"missing required key 'type' in events\[1\]: give one of 'uav_lost'") as info:
        load_scenario(write(tmp_path, text))
    assert info.value.line == line_of(text, "[[events]]", after=line_of(text, "uav = 2"))
    with pytest.raises(ScenarioError, match=r"missing required key 'step' in events\[0\]"):
        load_scenario(write(tmp_path, SCENARIO_TOML.replace("step = 40\n", "")))
    with pytest.raises(ScenarioTypeError, match=r"events must be an array of tables"):
        load_scenario(write(tmp_path, "events = 3\n" + SCENARIO_TOML.split("[[events]]")[0]))


# ------------------------------------------------------------------------------------------
# uav_lost


def test_lost_uav_stops_measuring_stays_put_and_its_team_goes_on():
    lost_at = 40
    r = simulate(three_aoa().replace(events=(UavLost(step=lost_at, uav=2),)), steps=160, seed=2)
    clean = simulate(three_aoa(), steps=160, seed=2)
    np.testing.assert_array_equal(r.positions[: lost_at + 1], clean.positions[: lost_at + 1])
    assert r.active[:lost_at, 2].all() and not r.active[lost_at:, 2].any() and r.active[:, :2].all()
    assert r.measured[:lost_at].all() and not r.measured[lost_at:, 2].any() and r.measured[lost_at:, :2].all()
    np.testing.assert_array_equal(r.positions[lost_at:, 2], np.broadcast_to(r.positions[lost_at, 2], (161 - lost_at, 2)))
    moved = step_lengths(r)
    np.testing.assert_allclose(moved[:, :2], 30.0, rtol=1e-9)
    assert np.all(moved[lost_at:, 2] == 0.0)
    assert r.can_localize.all()
    assert r.sensors[-1].tolist() == ["AOA", "AOA", "AOA"]  # AOA, AOA still localizes: no switch
    assert r.metadata["event_log"] == [{"step": lost_at, "message": "UAV 2 lost; its team goes on with ('AOA', 'AOA')"}]
    # The pair still localizes: the error ends within a few CRLB sigma, no NaN anywhere.
    assert np.all(np.isfinite(r.estimates)) and np.all(np.isfinite(r.positions))
    assert r.estimator_success[-10:].all()
    assert r.squared_error[-1, 0] < 25 * r.crlb_trace[-1, 0]
    assert r.area_1sigma[-1, 0] < r.area_1sigma[lost_at, 0]


def test_fixed_team_that_can_no_longer_measure_switches_to_a_permissible_combination():
    # TDOA, TDOA, TDOA minus one gives one range difference: not enough. The pair switches
    # to the only permissible combination of two UAVs, (AOA, AOA).
    s = close_scenario(("TDOA", "TDOA", "TDOA")).replace(events=(UavLost(step=10, uav=0),))
    r = simulate(s, steps=80, seed=0)
    assert r.sensors[9].tolist() == ["TDOA"] * 3
    assert r.sensors[10].tolist() == ["TDOA", "AOA", "AOA"] and r.sensors[-1].tolist() == ["TDOA", "AOA", "AOA"]
    assert r.measured[10:, 1:].all() and not r.measured[10:, 0].any()
    assert r.can_localize.all()
    assert "switches to ('AOA', 'AOA')" in r.metadata["event_log"][0]["message"]
    assert np.all(r.instant_area_1sigma[10:, 0] < np.inf)  # the pair measures enough for a fix each step
    assert r.squared_error[-1, 0] < 25 * r.crlb_trace[-1, 0]
    np.testing.assert_allclose(step_lengths(r)[:, 1:], 30.0, rtol=1e-9)


def test_dynamic_team_re_allocates_then_reports_it_cannot_localize(fig2):
    s = fig2.replace(events=(UavLost(step=5, uav=0), UavLost(step=12, uav=1)))
    r = simulate(s, steps=60, seed=0)
    # Team 0 of three: two left re-allocate among the permissible pairs, i.e. (AOA, AOA).
    assert r.sensors[6:12, 1:3].tolist() == [["AOA", "AOA"]] * 6
    assert r.can_localize[:12].all()
    # One left: no combination localizes. The estimate is held, the UAV loiters, the flags say so.
    assert not r.can_localize[12:, 0].any() and r.can_localize[:, 1].all()
    np.testing.assert_array_equal(r.estimates[12:, 0], np.broadcast_to(r.estimates[11, 0], (49, 2)))
    assert r.singular[12:, 0].all()
    assert not r.measured[12:, :3].any() and r.measured[12:, 3:].all()
    moved = step_lengths(r)
    np.testing.assert_allclose(moved[:, 2], 30.0, rtol=1e-9)  # it keeps flying ...
    assert np.all(turns(r)[12:, 2] == pytest.approx(s.max_turn, rel=1e-9))  # ... round a loiter circle
    radius = s.step_length / (2 * math.sin(s.max_turn / 2))
    loiter = r.positions[12:, 2]
    assert np.hypot(*(loiter[:, None] - loiter[None]).transpose(2, 0, 1)).max() <= 2 * radius * (1 + 1e-9)
    # The other team is untouched by team 0's loss (its measurements do not depend on it).
    assert np.all(np.isfinite(r.estimates)) and r.estimator_success[-5:, 1].all()
    assert "cannot localize" in r.metadata["event_log"][1]["message"]


def test_every_uav_lost_and_a_lost_uav_in_horizon_mode():
    s = three_aoa().replace(events=tuple(UavLost(step=k, uav=u) for u, k in ((0, 0), (1, 3), (2, 3))))
    r = simulate(s, steps=10, seed=1)
    assert not r.active[3:].any() and not r.measured[3:].any() and not r.can_localize[3:].any()
    assert np.all(step_lengths(r)[3:] == 0) and np.all(np.isfinite(r.positions))
    np.testing.assert_array_equal(r.estimates[3:, 0], np.broadcast_to(r.estimates[2, 0], (8, 2)))
    h = simulate(three_aoa().replace(events=(UavLost(step=4, uav=1),)), steps=10, seed=1, mode="horizon", horizon=4)
    assert h.metadata["mode"] == "horizon" and h.metadata["horizon"] == 4
    assert np.all(np.isfinite(h.positions)) and not h.active[4:, 1].any()
    np.testing.assert_allclose(step_lengths(h)[:, [0, 2]], 30.0, rtol=1e-9)
    assert (h.solver_status[4:] != "").all()  # the rebuilt horizon planner solves the pair's NLP


# ------------------------------------------------------------------------------------------
# sensor_dropout


def test_full_dropout_removes_exactly_that_uavs_measurements():
    s = three_aoa().replace(events=(SensorDropout(uav=1, start=10, stop=30),))
    r = simulate(s, steps=60, seed=3)
    assert not r.measured[10:30, 1].any() and r.measured[:10, 1].all() and r.measured[30:, 1].all()
    assert r.measured[:, [0, 2]].all()
    # Estimation and planning go on: two bearings a step still fix the emitter.
    assert r.estimator_success[10:30, 0].all() and np.all(r.instant_area_1sigma[10:30, 0] < np.inf)
    np.testing.assert_allclose(step_lengths(r), 30.0, rtol=1e-9)
    clean = simulate(three_aoa(), steps=60, seed=3)
    np.testing.assert_array_equal(r.estimates[:10], clean.estimates[:10])
    assert np.all(r.instant_area_1sigma[10:30, 0] > clean.instant_area_1sigma[10:30, 0])  # less information


def test_kind_dropout_silences_a_kind_and_a_dynamic_team_allocates_around_it(fig1e, fig2):
    # Team 0 of fig1e is SC, SC, AOA: without UAV 0's SC, UAV 1's SC has no partner either.
    r = simulate(fig1e.replace(events=(SensorDropout(uav=0, start=5, stop=15, kind="SC"),)), steps=20, seed=0)
    assert not r.measured[5:15, :2].any() and r.measured[5:15, 2:].all() and r.measured[15:].all()
    assert np.all(np.isfinite(r.estimates))
    # A dynamic team never gives UAV 1 the SC sensor while its SC is out.
    d = simulate(fig2.replace(events=(SensorDropout(uav=1, start=0, stop=40, kind="SC"),)), steps=45, seed=0)
    assert "SC" not in d.sensors[:40, 1].tolist() and d.measured[:40, :3].all()
    # Every sensor of a whole team out: no measurement, estimate held, nothing breaks.
    out = tuple(SensorDropout(uav=u, start=3, stop=9) for u in range(3))
    h = simulate(fig1e.replace(events=out), steps=12, seed=0)
    assert not h.measured[3:9, :3].any()
    np.testing.assert_array_equal(h.estimates[3:9, 0], np.broadcast_to(h.estimates[2, 0], (6, 2)))
    np.testing.assert_array_equal(h.estimator_success[3:9, 0], np.broadcast_to(h.estimator_success[2, 0], 6))
    assert np.all(np.isinf(h.instant_area_1sigma[3:9, 0])) and np.all(np.isfinite(h.area_1sigma[3:, 0]))
    np.testing.assert_array_equal(h.area_1sigma[3:9, 0], np.broadcast_to(h.area_1sigma[2, 0], 6))


# ------------------------------------------------------------------------------------------
# measurement_outlier


def test_outlier_offsets_follow_one_uavs_raw_observation():
    n = NoiseModel(sigma_aoa=1e-3, sigma_tdoa=2.0, sigma_sc=1e-4, gamma=1.0, scan_rate=3.0)
    P = np.array([[100.0, 0.0], [0.0, 400.0], [-900.0, 0.0], [0.0, -1600.0]])
    v = n.as_vector()
    s = np.zeros(2)
    r = np.hypot(*P.T)
    # AOA: only the UAV's own bearing moves.
    np.testing.assert_allclose(_outlier_offset(("AOA",) * 4, P, s, v, 2, 10.0), [0, 0, 10 * 1e-3 * 30.0, 0])
    # TDOA: the reference moves every range difference the other way; another UAV its own.
    np.testing.assert_allclose(_outlier_offset(("TDOA",) * 4, P, s, v, 0, 10.0), [-20 * 10.0] * 3)
    np.testing.assert_allclose(_outlier_offset(("TDOA",) * 4, P, s, v, 3, 10.0), [0, 0, 20 * 40.0])
    # SC: the two angles the UAV is part of, with opposite signs.
    np.testing.assert_allclose(_outlier_offset(("SC",) * 4, P, s, v, 1, 10.0), [10 * 3e-4 * 20.0, -10 * 3e-4 * 20.0, 0])
    # Mixed: blocks in AOA, TDOA, SC order.
    np.testing.assert_allclose(_outlier_offset(("SC", "AOA", "SC", "AOA"), P, s, v, 3, -1.0), [0, -1e-3 * math.sqrt(r[3]), 0])


# A single 100-sigma outlier (UAV 0's observation at `step`): with loss="huber" the estimate
# stays within 3 sigma (sqrt of the CRLB trace) of the outlier-free run at every later step,
# and within 5 sigma of the truth; the plain loss is dragged more than 10 sigma away.
OUTLIER_BOUND_SIGMA = 3.0


@pytest.mark.parametrize("sensors, step", [(("SC", "SC", "AOA"), 3), (("TDOA", "TDOA", "AOA"), 20)])
def test_robust_loss_keeps_the_estimate_within_the_stated_bound(sensors, step):
    s = close_scenario(sensors)
    wild = s.replace(events=(MeasurementOutlier(step=step, uav=0, sigmas=100.0),))
    runs = {loss: (simulate(s, steps=80, seed=4, loss=loss), simulate(wild, steps=80, seed=4, loss=loss)) for loss in ("l2", "huber")}
    for loss, (clean, dirty) in runs.items():
        np.testing.assert_array_equal(dirty.estimates[:step], clean.estimates[:step])  # nothing before the outlier
        assert dirty.metadata["loss"] == loss
    clean, dirty = runs["huber"]
    sigma = np.sqrt(clean.crlb_trace[step:, 0])
    shift = np.hypot(*(dirty.estimates[step:, 0] - clean.estimates[step:, 0]).T)
    assert np.all(shift <= OUTLIER_BOUND_SIGMA * sigma), (shift / sigma).max()
    assert np.all(np.sqrt(dirty.squared_error[step:, 0]) <= 5.0 * sigma)
    clean, dirty = runs["l2"]
    shift = np.hypot(*(dirty.estimates[step:, 0] - clean.estimates[step:, 0]).T)
    assert shift.max() > 10.0 * np.sqrt(clean.crlb_trace[step, 0])  # the outlier is real
    with pytest.raises(ValueError, match="loss must be one of"):
        simulate(s, steps=2, loss="L1")
    with pytest.raises(ValueError, match="loss_scale must be > 0"):
        simulate(s, steps=2, loss="huber", loss_scale=0.0)


# ------------------------------------------------------------------------------------------
# gps_noise


def test_gps_noise_reaches_planner_and_estimator_while_the_uavs_fly_exactly():
    s = three_aoa()
    clean = simulate(s, steps=80, seed=5)
    noisy = simulate(s.replace(events=(GpsNoise(sigma=50.0, start=20),)), steps=80, seed=5)
    # Nothing changes before the noise starts (its draws come from a separate stream) ...
    np.testing.assert_array_equal(noisy.positions[:21], clean.positions[:21])
    np.testing.assert_array_equal(noisy.estimates[:20], clean.estimates[:20])
    # ... then the planner steers from noisy positions, but the UAVs fly exactly: one step
    # length a step, within the turn limit.
    assert not np.array_equal(noisy.positions[22:], clean.positions[22:])
    np.testing.assert_allclose(step_lengths(noisy), s.step_length, rtol=1e-9)
    assert np.all(turns(noisy) <= s.max_turn * (1 + 1e-9))
    assert not np.array_equal(noisy.estimates[20:], clean.estimates[20:])
    assert np.all(np.isfinite(noisy.estimates)) and noisy.measured.all()
    # A zero sigma is no noise at all, and one UAV's noise leaves the others' reports exact.
    zero = simulate(s.replace(events=(GpsNoise(sigma=0.0),)), steps=30, seed=5)
    np.testing.assert_array_equal(zero.positions, clean.positions[:31])
    one = simulate(s.replace(events=(GpsNoise(sigma=50.0, uav=1, start=0, stop=10),)), steps=30, seed=5)
    np.testing.assert_allclose(step_lengths(one), s.step_length, rtol=1e-9)
    # Seeded: the same run twice is the same run.
    again = simulate(s.replace(events=(GpsNoise(sigma=50.0, start=20),)), steps=80, seed=5)
    np.testing.assert_array_equal(again.positions, noisy.positions)


def test_all_faults_together_finish_without_nan(fig1e):
    events = (
        UavLost(step=20, uav=3), UavLost(step=40, uav=0), SensorDropout(uav=4, start=50, stop=70),
        SensorDropout(uav=1, start=10, stop=30, kind="SC"), MeasurementOutlier(step=60, uav=5), GpsNoise(sigma=10.0, start=80, stop=120),
    )
    r = simulate(fig1e.replace(events=events), steps=150, seed=0, loss="huber")
    for name in ("positions", "headings", "estimates", "squared_error"):
        assert np.all(np.isfinite(getattr(r, name))), name
    assert [e["step"] for e in r.metadata["event_log"]] == [20, 40]
    assert r.metadata["events"] == [event_to_dict(e) for e in events]
    assert r.can_localize.all()  # both teams found a permissible combination each time
    assert r.active.sum(axis=1)[-1] == 4


def test_the_documented_events_example_loads(tmp_path):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenario-format.md").read_text(encoding="utf-8")
    block = re.search(r"## A complete example.*?```toml\n(.*?)```", text, re.S).group(1)
    s = load_scenario(write(tmp_path, block))
    assert s.events == (
        UavLost(step=600, uav=2),
        SensorDropout(uav=4, start=100, stop=160, kind="SC"),
        MeasurementOutlier(step=80, uav=1, sigmas=100.0),
        GpsNoise(sigma=15.0, start=200, stop=400, uav=3),
    )
    r = simulate(s, steps=5, seed=0)
    assert np.all(np.isfinite(r.positions)) and r.metadata["events"] == [event_to_dict(e) for e in s.events]
