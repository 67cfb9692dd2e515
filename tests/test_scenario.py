"""Tests of planner.scenario: validation, properties, the TOML loader and writer."""

from __future__ import annotations

import json
import math
import pickle
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from models import NoiseModel
from planner.scenario import (
    DYNAMIC,
    Scenario,
    ScenarioError,
    ScenarioTypeError,
    Team,
    Threat,
    dump_scenario_toml,
    load_scenario,
    n_measurements,
    save_scenario,
    scenario_from_dict,
    scenario_to_dict,
)

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples" / "scenarios").glob("*.toml"))
NOISE = NoiseModel(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7)


def make_team(**changes) -> Team:
    args = dict(
        emitter=[0.0, 0.0],
        initial_guess=[1000.0, -500.0],
        uav_positions=[[30e3, 0.0], [30e3, 2e3], [31e3, 1e3]],
        sensors=("SC", "SC", "AOA"),
        beta=5.0,
        hard_radius=5e3,
    )
    args.update(changes)
    return Team(**args)


def make_scenario(**changes) -> Scenario:
    args = dict(
        teams=(
            make_team(),
            make_team(emitter=[20e3, 30e3], initial_guess=[18e3, 31e3], uav_positions=[[0, -10e3], [2e3, -10e3]],
                      sensors=("AOA", "AOA"), beta=8.0, hard_radius=8e3),
        ),
        threats=(Threat([15e3, 3e3], 500.0), Threat([10e3, 10e3], 2000.0)),
        noise=NOISE,
    )
    args.update(changes)
    return Scenario(**args)


MINIMAL_TOML = """\
speed = 30
[noise]
sigma_aoa = 1e-6
sigma_tdoa = 0.001
sigma_sc = 1e-7

[[teams]]
emitter = [0, 0]
initial_guess = [1000, -500]
uav_positions = [[30000, 0], [30000, 2000]]
sensors = ["AOA", "AOA"]
beta = 5
hard_radius = 5000

[[teams]]
emitter = [20000, 30000]
initial_guess = [18000, 31000]
uav_positions = [[0, -10000], [2000, -10000]]
sensors = "dynamic"
beta = 8
hard_radius = 8000

[[threats]]
center = [15000, 3000]
kappa = 500
"""


def write(tmp_path: Path, text: str, name: str = "scen.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), start=1) if needle in line)


# ------------------------------------------------------------------------------------------
# Threat


def test_threat_valid_and_readonly():
    threat = Threat([1, 2], 500)
    assert threat.center.dtype == float and threat.center.tolist() == [1.0, 2.0]
    assert threat.kappa == 500.0 and isinstance(threat.kappa, float)
    with pytest.raises(ValueError):
        threat.center[0] = 5.0
    assert Threat([1.0, 2.0], 500.0) == threat and hash(Threat([1.0, 2.0], 500.0)) == hash(threat)
    assert Threat([1.0, 2.5], 500.0) != threat


@pytest.mark.parametrize(
    "center, kappa, exc, match",
    [
        ([np.nan, 0], 500, ValueError, "center must be finite"),
        ([0, 0, 0], 500, ValueError, r"center must have shape \(2,\)"),
        (["a", 0], 500, TypeError, "center"),
        ([0, 0], 0.0, ValueError, "kappa must be > 0, got 0.0"),
        ([0, 0], -1, ValueError, "kappa must be > 0"),
        ([0, 0], math.inf, ValueError, "kappa must be finite"),
        ([0, 0], "500", TypeError, "kappa must be a real number"),
    ],
)
def test_threat_rejects(center, kappa, exc, match):
    with pytest.raises(exc, match=match):
        Threat(center, kappa)


# ------------------------------------------------------------------------------------------
# Team


def test_team_valid():
    team = make_team(sensors=["sc", "Sc", "aoa"])
    assert team.sensors == ("SC", "SC", "AOA")
    assert team.n_uavs == 3 and not team.is_dynamic
    for arr in (team.emitter, team.initial_guess, team.uav_positions, team.uav_headings):
        assert arr.dtype == float and not arr.flags.writeable
    assert team.uav_positions.shape == (3, 2) and team.uav_headings.shape == (3,)
    assert make_team(sensors="Dynamic").sensors == DYNAMIC
    assert make_team(sensors=DYNAMIC).is_dynamic


def test_team_arrays_readonly_and_copied():
    positions = np.array([[30e3, 0.0], [30e3, 2e3], [31e3, 1e3]])
    team = make_team(uav_positions=positions)
    positions[0, 0] = 1.0
    assert team.uav_positions[0, 0] == 30e3
    with pytest.raises(ValueError):
        team.uav_positions[0, 0] = 0.0


def test_default_headings_point_at_initial_guess():
    team = make_team()
    direction = team.initial_guess - team.uav_positions
    direction /= np.hypot(*direction.T)[:, None]
    np.testing.assert_allclose(np.column_stack([np.cos(team.uav_headings), np.sin(team.uav_headings)]), direction, atol=1e-12)


def test_explicit_headings_and_equality():
    team = make_team(uav_headings=[0.0, 1.0, -1.0])
    assert team.uav_headings.tolist() == [0.0, 1.0, -1.0]
    default = make_team()
    assert make_team(uav_headings=default.uav_headings) == default
    assert team != default
    assert make_team() == make_team() and hash(make_team()) == hash(make_team())
    assert make_team(name="alpha") != make_team()


@pytest.mark.parametrize(
    "changes, exc, match",
    [
        (dict(emitter=[np.nan, 0.0]), ValueError, "emitter must be finite"),
        (dict(emitter=[0.0]), ValueError, "emitter must have shape"),
        (dict(initial_guess=[np.inf, 0.0]), ValueError, "initial_guess must be finite"),
        (dict(initial_guess="here"), TypeError, "initial_guess must be a point"),
        (dict(uav_positions=[]), ValueError, "uav_positions must hold at least one UAV"),
        (dict(uav_positions=np.zeros((0, 2))), ValueError, "uav_positions must hold at least one UAV"),
        (dict(uav_positions=[[1.0, 2.0, 3.0]]), ValueError, r"uav_positions must have shape \(n, 2\)"),
        (dict(uav_positions=[[30e3, np.nan], [30e3, 2e3], [31e3, 1e3]]), ValueError, "uav_positions must be finite"),
        (dict(uav_positions=[["a", 0.0]]), TypeError, "uav_positions"),
        (dict(sensors=("SC", "SC", "XYZ")), ValueError, r"sensors\[2\] must be one of"),
        (dict(sensors=("SC", "SC")), ValueError, r"sensors must name one sensor kind per UAV \(3\), got 2"),
        (dict(sensors=("TDOA", "AOA", "AOA")), ValueError, "sensors: a single TDOA UAV measures nothing"),
        (dict(sensors=("SC", "AOA", "AOA")), ValueError, "sensors: a single SC UAV measures nothing"),
        (dict(sensors="AOA"), ValueError, "sensors must be 'dynamic' or a sequence"),
        (dict(sensors=3), TypeError, "sensors must be a sequence"),
        (dict(beta=-1.0), ValueError, "beta must be >= 0, got -1.0"),
        (dict(beta=np.nan), ValueError, "beta must be finite"),
        (dict(beta="5"), TypeError, "beta must be a real number"),
        (dict(hard_radius=-5.0), ValueError, re.escape("hard_radius must be > 0, got -5.0")),
        (dict(hard_radius=0), ValueError, "hard_radius must be > 0"),
        (dict(hard_radius=math.inf), ValueError, "hard_radius must be finite"),
        (dict(uav_headings=[0.0, 1.0]), ValueError, r"uav_headings must have shape \(3,\)"),
        (dict(uav_headings=[0.0, np.nan, 1.0]), ValueError, "uav_headings must be finite"),
        (dict(uav_headings=["a", "b", "c"]), TypeError, "uav_headings"),
        (dict(initial_guess=[0.0, 0.0]), ValueError, "initial_guess .* coincides with the emitter"),
        (dict(uav_positions=[[30e3, 0.0], [0.0, 0.0], [31e3, 1e3]]), ValueError, r"uav_positions\[1\] .* coincides with the emitter"),
        (dict(uav_positions=[[30e3, 0.0], [30e3, 2e3], [30e3, 0.0]]), ValueError, r"uav_positions\[2\] .* duplicates uav_positions\[0\]"),
        (dict(uav_positions=[[30e3, 0.0], [3e3, 0.0], [31e3, 1e3]]), ValueError, r"uav_positions\[1\] .* inside the team's hard_radius"),
        (dict(name=5), TypeError, "name must be a string"),
    ],
)
def test_team_rejects(changes, exc, match):
    with pytest.raises(exc, match=match):
        make_team(**changes)


@pytest.mark.parametrize(
    "positions, sensors",
    [
        ([[30e3, 0.0]], ("AOA",)),
        ([[30e3, 0.0], [30e3, 2e3]], ("TDOA", "TDOA")),
        ([[30e3, 0.0], [30e3, 2e3]], ("SC", "SC")),
    ],
)
def test_team_needs_two_measurements(positions, sensors):
    with pytest.raises(ValueError, match="sensors .* give 1 scalar measurement"):
        make_team(uav_positions=positions, sensors=sensors)


def test_dynamic_team_needs_two_uavs():
    with pytest.raises(ValueError, match="sensors = 'dynamic' needs a team of >= 2 UAVs, got 1"):
        make_team(uav_positions=[[30e3, 0.0]], sensors="dynamic")
    make_team(uav_positions=[[30e3, 0.0], [30e3, 2e3]], sensors="dynamic")


@pytest.mark.parametrize(
    "sensors, count",
    [(("AOA", "AOA"), 2), (("TDOA", "TDOA", "TDOA"), 2), (("SC", "SC", "AOA"), 2), (("TDOA", "TDOA", "AOA"), 2),
     (("SC", "SC", "TDOA", "TDOA"), 2), (("AOA",) * 4, 4), (("SC",) * 4, 3)],
)
def test_n_measurements(sensors, count):
    assert n_measurements(sensors) == count


def test_team_uav_on_hard_radius_boundary_is_allowed():
    make_team(initial_guess=[25e3, 0.0], uav_positions=[[30e3, 0.0], [30e3, 2e3], [31e3, 1e3]])


# ------------------------------------------------------------------------------------------
# Scenario


def test_scenario_properties():
    s = make_scenario(speed=25.0, dt=2.0, turn_rate_deg=4.0)
    assert s.n_teams == 2 and s.n_uavs == 5
    assert s.team_of_uav.tolist() == [0, 0, 0, 1, 1] and s.team_of_uav.dtype.kind == "i"
    assert s.team_slices == [slice(0, 3), slice(3, 5)]
    assert s.uav_positions.shape == (5, 2) and s.uav_headings.shape == (5,)
    for team, sl in zip(s.teams, s.team_slices):
        np.testing.assert_array_equal(s.uav_positions[sl], team.uav_positions)
        np.testing.assert_array_equal(s.uav_headings[sl], team.uav_headings)
    assert s.step_length == 50.0
    assert s.turn_rate == pytest.approx(math.radians(4.0))
    assert s.max_turn == pytest.approx(math.radians(8.0))
    assert s.emitters.tolist() == [[0.0, 0.0], [20e3, 30e3]]
    assert s.initial_guesses.shape == (2, 2)
    assert s.threat_centers.shape == (2, 2) and s.threat_kappas.tolist() == [500.0, 2000.0]
    assert make_scenario(threats=()).threat_centers.shape == (0, 2)


def test_scenario_defaults_and_replace():
    s = make_scenario()
    assert (s.speed, s.dt, s.turn_rate_deg, s.clearance, s.information) == (30.0, 1.0, 5.0, 20.0, "instantaneous")
    assert isinstance(s.teams, tuple) and isinstance(s.threats, tuple)
    t = s.replace(information="cumulative")
    assert t.information == "cumulative" and t != s and t.teams == s.teams
    assert make_scenario(teams=list(s.teams)) == s and hash(make_scenario()) == hash(s)
    with pytest.raises(ValueError, match="speed"):
        s.replace(speed=0.0)


@pytest.mark.parametrize(
    "changes, exc, match",
    [
        (dict(teams=()), ValueError, "teams must hold at least one Team"),
        (dict(teams=make_team()), TypeError, "teams must be a sequence of Team"),
        (dict(teams=(make_team(), "team")), TypeError, r"teams\[1\] must be a Team"),
        (dict(threats=(([0, 0], 500),)), TypeError, r"threats\[0\] must be a Threat"),
        (dict(threats=None), TypeError, "threats must be a sequence of Threat"),
        (dict(noise={"sigma_aoa": 1}), TypeError, "noise must be a models.NoiseModel"),
        (dict(speed=0.0), ValueError, "speed must be > 0, got 0.0"),
        (dict(speed=np.nan), ValueError, "speed must be finite"),
        (dict(dt=-1.0), ValueError, "dt must be > 0"),
        (dict(turn_rate_deg=-5.0), ValueError, re.escape("turn_rate_deg must be > 0, got -5.0")),
        (dict(clearance=0.0), ValueError, "clearance must be > 0"),
        (dict(information="sometimes"), ValueError, "information must be one of .*instantaneous.*cumulative"),
        (dict(name=None), TypeError, "name must be a string"),
        (dict(description=3), TypeError, "description must be a string"),
    ],
)
def test_scenario_rejects(changes, exc, match):
    with pytest.raises(exc, match=match):
        make_scenario(**changes)


def test_scenario_rejects_duplicate_uavs_across_teams():
    second = make_team(emitter=[20e3, 30e3], initial_guess=[18e3, 31e3], uav_positions=[[0, -10e3], [30e3, 2e3]],
                       sensors=("AOA", "AOA"))
    with pytest.raises(ValueError, match=r"teams\[1\]\.uav_positions\[1\] .* duplicates teams\[0\]\.uav_positions\[1\]"):
        make_scenario(teams=(make_team(), second))


def test_scenario_rejects_uav_on_threat():
    with pytest.raises(ValueError, match=r"teams\[0\]\.uav_positions\[2\] .* sits on threats\[1\]\.center"):
        make_scenario(threats=(Threat([15e3, 3e3], 500.0), Threat([31e3, 1e3], 100.0)))


# ------------------------------------------------------------------------------------------
# the example files


@pytest.fixture(scope="module")
def examples() -> dict[str, Scenario]:
    return {path.stem: load_scenario(path) for path in EXAMPLES}


def test_all_example_files_present(examples):
    assert set(examples) == {"fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed", "fig2_dynamic", "dynamic12", "zones_concave",
                             "lookahead_bunched", "lookahead_pocket", "lookahead_threat"}


@pytest.mark.parametrize(
    "stem, sensors1, sensors2, sigma_sc",
    [
        ("fig1a_sc_sc", ("SC", "SC", "SC"), ("SC", "SC", "SC"), 1e-7),
        ("fig1d_tdoa_aoa", ("TDOA", "TDOA", "TDOA"), ("AOA", "AOA", "AOA"), 1e-7),
        ("fig1e_mixed", ("SC", "SC", "AOA"), ("TDOA", "TDOA", "AOA"), 1e-7),
        ("fig2_dynamic", DYNAMIC, DYNAMIC, 5e-8),
    ],
)
def test_example_parameters(examples, stem, sensors1, sensors2, sigma_sc):
    s = examples[stem]
    assert s.name == stem
    assert [t.sensors for t in s.teams] == [sensors1, sensors2]
    assert (s.speed, s.dt, s.turn_rate_deg, s.clearance) == (30.0, 1.0, 5.0, 20.0)
    assert s.noise.sigma_sc == sigma_sc and s.noise.sigma_tdoa == 0.0015 and s.noise.gamma == 0.8
    assert s.noise.sigma_aoa == pytest.approx(2 * math.pi * 1e-5 / 180, rel=1e-14)
    assert s.noise.scan_rate == pytest.approx(math.pi, rel=1e-15)
    assert s.emitters.tolist() == [[0.0, 0.0], [20e3, 30e3]]
    assert [t.beta for t in s.teams] == [5.0, 8.0] and [t.hard_radius for t in s.teams] == [5e3, 8e3]
    assert s.threat_kappas.tolist() == [500.0, 500.0, 2000.0]
    assert [t.n_uavs for t in s.teams] == [3, 3]


def test_examples_share_one_geometry(examples):
    reference = examples["fig1a_sc_sc"]
    for name, s in examples.items():
        # not the paper's geometry: one large team; restricted airspace; the look-ahead scenarios
        if name in ("dynamic12", "zones_concave") or name.startswith("lookahead_"):
            continue
        np.testing.assert_array_equal(s.uav_positions, reference.uav_positions)
        np.testing.assert_array_equal(s.initial_guesses, reference.initial_guesses)
        np.testing.assert_array_equal(s.threat_centers, reference.threat_centers)


def test_dynamic12_is_one_large_dynamic_team_far_out(examples):
    s, paper = examples["dynamic12"], examples["fig2_dynamic"]
    (team,) = s.teams
    assert team.n_uavs == 12 and team.is_dynamic and s.noise == paper.noise
    gaps = np.hypot(*(team.uav_positions[:, None] - team.uav_positions[None]).transpose(2, 0, 1))
    assert gaps[np.triu_indices(12, 1)].min() >= 300.0
    assert np.hypot(*(team.uav_positions - team.emitter).T).min() > 35e3
    np.testing.assert_array_equal(team.emitter, paper.teams[0].emitter)
    np.testing.assert_array_equal(team.initial_guess, paper.teams[0].initial_guess)
    np.testing.assert_array_equal(s.threat_centers, paper.threat_centers)


def test_lookahead_bunched_starts_bunched_far_out(examples):
    """Each team's UAVs start 150 m apart (no closer than min_separation), 38-42 km out; team 1 in
    a column on the line to its emitter, team 2 abreast across it; the paper's emitters, guesses, noise."""
    s, paper = examples["lookahead_bunched"], examples["fig1a_sc_sc"]
    assert s.min_separation == 100.0 and s.noise == paper.noise and s.threats == ()
    np.testing.assert_array_equal(s.emitters, paper.emitters)
    np.testing.assert_array_equal(s.initial_guesses, paper.initial_guesses)
    for team, ref, along in zip(s.teams, paper.teams, (True, False)):
        assert team.sensors == ("SC", "SC", "SC") and (team.beta, team.hard_radius) == (ref.beta, ref.hard_radius)
        P = team.uav_positions
        gaps = np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1))[np.triu_indices(3, 1)]
        assert s.min_separation < gaps.min() and np.sort(gaps)[:2] == pytest.approx([150.0, 150.0], abs=0.1)
        assert np.all((38e3 < np.hypot(*(P - team.emitter).T)) & (np.hypot(*(P - team.emitter).T) < 42e3))
        # collinear: the line through the UAVs is along (team 1) or across (team 2) the line to the emitter
        row = (P[-1] - P[0]) / np.hypot(*(P[-1] - P[0]))
        to_emitter = (team.emitter - P.mean(axis=0)) / np.hypot(*(team.emitter - P.mean(axis=0)))
        off = P[1] - P[0]
        assert abs(row[0] * off[1] - row[1] * off[0]) < 1.0  # the middle UAV is within a metre of the row
        assert abs(row @ to_emitter) == pytest.approx(1.0 if along else 0.0, abs=1e-3)


def test_lookahead_pocket_zone_lies_across_the_direct_line(examples):
    """The C-shaped zone is concave, its pocket opens towards the team, and the straight line from
    every start to the emitter crosses the zone (the centroid's runs the pocket's full depth); the
    starts and the hard circle are kilometres clear of it."""
    from matplotlib.path import Path as MplPath

    s = examples["lookahead_pocket"]
    (team,) = s.teams
    (zone,) = s.no_fly_zones
    V = np.asarray(zone.vertices)
    edges = np.roll(V, -1, axis=0) - V
    nxt = np.roll(edges, -1, axis=0)
    turns = np.sign(edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0])
    assert len(set(turns.tolist())) == 2  # reflex corners: concave
    inside = MplPath(V).contains_points
    x0, y0, x1, y1 = *V.min(axis=0), *V.max(axis=0)
    box = np.stack(np.meshgrid(np.linspace(x0, x1, 81)[1:-1], np.linspace(y0, y1, 101)[1:-1]), -1).reshape(-1, 2)
    pocket = box[~inside(box)]  # the bounding box's part outside the zone: the pocket
    assert pocket[:, 0].max() == pytest.approx(x1, abs=100) and team.uav_positions[:, 0].min() > x1 + 15e3  # open to the team's side
    assert np.ptp(pocket[:, 0]) == pytest.approx(2.5e3, abs=100) and np.ptp(pocket[:, 1]) == pytest.approx(6e3, abs=150)
    t = np.linspace(0.0, 1.0, 3001)[:, None]
    for start in (*team.uav_positions, team.uav_positions.mean(axis=0)):
        line = start + t * (team.emitter - start)
        assert inside(line).any()  # crosses the zone
    centroid = team.uav_positions.mean(axis=0)
    line = centroid + t * (team.emitter - centroid)
    in_pocket = (~inside(line)) & (line[:, 0] > x0) & (line[:, 0] < x1) & (line[:, 1] > y0) & (line[:, 1] < y1)
    step = np.hypot(*(team.emitter - centroid)) / (len(t) - 1)
    assert in_pocket.sum() * step == pytest.approx(2.5e3, abs=50)  # through the pocket's depth, to its back wall
    assert x0 - (team.emitter[0] + team.hard_radius) > 4e3  # the hard circle is clear of the zone


def test_lookahead_threat_hard_circle_on_the_direct_line(examples):
    """The threat's hard circle covers the straight line from the column of starts to the emitter,
    kilometres from the starts and from the team's hard circle; the UAVs start 150 m apart in a column."""
    s = examples["lookahead_threat"]
    (team,) = s.teams
    (threat,) = s.threats
    P, c, e = team.uav_positions, np.asarray(threat.center), np.asarray(team.emitter)
    assert threat.hard_radius == 3e3 and team.sensors == ("AOA", "AOA", "AOA")
    gaps = np.hypot(*(P[:, None] - P[None]).transpose(2, 0, 1))[np.triu_indices(3, 1)]
    assert s.min_separation < gaps.min() and np.sort(gaps)[:2] == pytest.approx([150.0, 150.0])
    for start in P:
        d = e - start
        foot = start + np.clip((c - start) @ d / (d @ d), 0, 1) * d
        assert np.hypot(*(foot - c)) < threat.hard_radius / 2  # the line passes well inside the hard circle
        assert np.hypot(*(start - c)) - threat.hard_radius > 7e3
    assert np.hypot(*(c - e)) - threat.hard_radius - team.hard_radius > 5e3


def test_example_geometry_as_designed(examples):
    """Paths cross, starts 35-45 km out, guesses a few km off, threats clear of starts and circles."""
    s = examples["fig1a_sc_sc"]
    starts = [t.uav_positions.mean(axis=0) for t in s.teams]
    ends = [t.emitter for t in s.teams]
    for team, start in zip(s.teams, starts):
        assert np.all((35e3 < np.hypot(*(team.uav_positions - team.emitter).T)) & (np.hypot(*(team.uav_positions - team.emitter).T) < 45e3))
        gaps = [np.hypot(*(a - b)) for i, a in enumerate(team.uav_positions) for b in team.uav_positions[:i]]
        assert 1e3 <= min(gaps) and max(gaps) <= 2.5e3
        assert 1e3 < np.hypot(*(team.initial_guess - team.emitter)) < 5e3
        flight = (np.hypot(*(start - team.emitter)) - team.hard_radius) / s.speed
        assert 1000 < flight < 1500
    # the two straight routes (centroid -> emitter) intersect inside both segments
    a, b = np.linalg.solve(np.column_stack([ends[0] - starts[0], starts[1] - ends[1]]), starts[1] - starts[0])
    assert 0.2 < a < 0.8 and 0.2 < b < 0.8
    # The threats shape the approach, not the start or the circling: each lies more than
    # 3 kappa from every start and every hard circle. That the paths meet them (1-4 kappa)
    # is a closed-loop claim, tested in tests/test_paper_claims.py.
    for center, kappa in zip(s.threat_centers, s.threat_kappas):
        assert np.hypot(*(s.uav_positions - center).T).min() > 3 * kappa
        for team in s.teams:
            assert np.hypot(*(center - team.emitter)) - team.hard_radius > 3 * kappa


def test_docs_example_loads(tmp_path):
    text = (ROOT / "docs" / "scenario-format.md").read_text(encoding="utf-8")
    block = re.search(r"## A complete example.*?```toml\n(.*?)```", text, re.S).group(1)
    s = load_scenario(write(tmp_path, block))
    assert s.n_teams == 2 and s.teams[1].is_dynamic and s.threat_kappas.tolist() == [500.0, 2000.0]
    assert s.teams[0].uav_headings == pytest.approx(np.radians([-147.0, -150.0, -148.0]))


# ------------------------------------------------------------------------------------------
# the loader


def test_minimal_file(tmp_path):
    s = load_scenario(write(tmp_path, MINIMAL_TOML))
    assert s.speed == 30.0 and isinstance(s.speed, float)
    assert s.teams[0].sensors == ("AOA", "AOA") and s.teams[1].sensors == DYNAMIC
    assert s.noise.gamma == 0.8 and s.noise.scan_rate == math.pi
    assert s.threats == (Threat([15e3, 3e3], 500.0),)
    assert load_scenario(str(write(tmp_path, MINIMAL_TOML))) == s


def test_threats_optional(tmp_path):
    text = MINIMAL_TOML.split("[[threats]]")[0]
    assert load_scenario(write(tmp_path, text)).threats == ()


def test_unit_suffixes_convert(tmp_path):
    text = (
        MINIMAL_TOML.replace("emitter = [0, 0]", "emitter_km = [1.5, -2]")
        .replace("uav_positions = [[30000, 0], [30000, 2000]]", "uav_positions_km = [[30, 0], [30, 2.5]]\nuav_headings_deg = [90, -45]")
        .replace("hard_radius = 5000", "hard_radius_km = 4.5")
        .replace("kappa = 500", "kappa_km = 0.75")
        .replace("center = [15000, 3000]", "center_km = [15, 3.25]")
        .replace("initial_guess = [1000, -500]", "initial_guess_km = [1, -0.5]")
        .replace("sigma_aoa = 1e-6", "sigma_aoa_deg = 0.001\nscan_rate_deg = 180")
        .replace("speed = 30", "speed = 30\nturn_rate = 0.1\nclearance_km = 0.025")
    )
    s = load_scenario(write(tmp_path, text))
    team = s.teams[0]
    assert team.emitter.tolist() == [1500.0, -2000.0]
    assert team.initial_guess.tolist() == [1000.0, -500.0]
    assert team.uav_positions.tolist() == [[30e3, 0.0], [30e3, 2500.0]]
    assert team.uav_headings == pytest.approx([math.pi / 2, -math.pi / 4], rel=1e-15)
    assert team.hard_radius == 4500.0
    assert s.threats[0].kappa == 750.0 and s.threats[0].center.tolist() == [15e3, 3250.0]
    assert s.noise.sigma_aoa == pytest.approx(math.radians(0.001), rel=1e-15)
    assert s.noise.scan_rate == pytest.approx(math.pi, rel=1e-15)
    assert s.turn_rate_deg == pytest.approx(math.degrees(0.1), rel=1e-15)
    assert s.turn_rate == pytest.approx(0.1, rel=1e-15)
    assert s.clearance == 25.0


@pytest.mark.parametrize(
    "old, new, field",
    [
        ("hard_radius = 5000", "hard_radius = 5000\nhard_radius_km = 5", "teams[0].hard_radius_km"),
        ("emitter = [0, 0]", "emitter = [0, 0]\nemitter_km = [0, 0]", "teams[0].emitter_km"),
        ("speed = 30", "speed = 30\nturn_rate = 0.1\nturn_rate_deg = 5", "turn_rate"),
        ("sigma_aoa = 1e-6", "sigma_aoa = 1e-6\nsigma_aoa_deg = 1e-4", "noise.sigma_aoa_deg"),
        ("kappa = 500", "kappa = 500\nkappa_km = 0.5", "threats[0].kappa_km"),
    ],
)
def test_both_unit_forms_is_an_error(tmp_path, old, new, field):
    text = MINIMAL_TOML.replace(old, new)
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError, match="given twice") as info:
        load_scenario(path)
    assert info.value.field == field and str(path) in str(info.value)
    assert info.value.line == line_of(text, field.rsplit(".", 1)[-1] + " =")


def test_unknown_key_names_file_path_line_and_suggestion(tmp_path):
    text = MINIMAL_TOML.replace("hard_radius = 8000", "hard_radus = 8000")
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    line = line_of(text, "hard_radus")
    assert err.file == str(path) and err.field == "teams[1].hard_radus" and err.line == line
    assert str(err) == f"{path}, line {line}: unknown key 'teams[1].hard_radus'; did you mean 'hard_radius'?"
    assert isinstance(err, ValueError)


@pytest.mark.parametrize(
    "old, new, field, suggestion",
    [
        ("speed = 30", "sped = 30", "sped", "speed"),
        ("sigma_sc = 1e-7", "sigma_sc = 1e-7\ngama = 0.8", "noise.gama", "gamma"),
        ("kappa = 500", "kappa = 500\ncentre = [0, 0]", "threats[0].centre", "center"),
        ("beta = 5", "beta = 5\nuav_heading_deg = [0, 0]", "teams[0].uav_heading_deg", "uav_headings_deg"),
        ("speed = 30", "speed = 30\n[nosie]\nx = 1", "nosie", "noise"),
    ],
)
def test_unknown_keys_everywhere(tmp_path, old, new, field, suggestion):
    text = MINIMAL_TOML.replace(old, new)
    with pytest.raises(ScenarioError, match=f"did you mean '{suggestion}'") as info:
        load_scenario(write(tmp_path, text))
    assert info.value.field == field
    assert info.value.line == line_of(text, field.rsplit(".", 1)[-1])


def test_unknown_key_without_close_match_lists_valid_keys(tmp_path):
    with pytest.raises(ScenarioError, match="valid keys here: .*hard_radius_km"):
        load_scenario(write(tmp_path, MINIMAL_TOML.replace("beta = 5", "beta = 5\nzzz = 1")))


# [[events]] is no longer reserved (issue 7): tests/test_events.py covers it.
@pytest.mark.parametrize("extra, key", [("[horizon]\nsteps = 5\n", "horizon"), ("[run]\nseed = 1\n", "run")])
def test_reserved_tables_are_rejected_for_now(tmp_path, extra, key):
    text = MINIMAL_TOML + "\n" + extra
    with pytest.raises(ScenarioError, match=f"'{key}' is reserved") as info:
        load_scenario(write(tmp_path, text))
    assert info.value.field == key and info.value.line == line_of(text, f"{key}]")


@pytest.mark.parametrize(
    "old, new, field, expected, given",
    [
        ("beta = 5", 'beta = "five"', "teams[0].beta", "a number", "string 'five'"),
        ("speed = 30", "speed = true", "speed", "a number", "boolean True"),
        ("emitter = [0, 0]", 'emitter = "origin"', "teams[0].emitter", r"an array \[x, y\]", "string 'origin'"),
        ("emitter = [0, 0]", 'emitter = [0, "0"]', "teams[0].emitter[1]", "a number", "string '0'"),
        ("uav_positions = [[30000, 0], [30000, 2000]]", "uav_positions = [30000, 0]", "teams[0].uav_positions[0]", r"an array \[x, y\]", "integer 30000"),
        ('sensors = ["AOA", "AOA"]', "sensors = 2", "teams[0].sensors", '"dynamic" or an array of sensor kinds', "integer 2"),
        ('sensors = ["AOA", "AOA"]', 'sensors = ["AOA", 1]', "teams[0].sensors[1]", "a sensor kind string", "integer 1"),
        ("speed = 30", 'speed = 30\ninformation = 1', "information", "a string", "integer 1"),
        ("speed = 30", 'speed = 30\nname = 1979-05-27', "name", "a string", "date"),
        ("beta = 5", "beta = 5\nuav_headings = [0, 'x']", "teams[0].uav_headings[1]", "a number", "string 'x'"),
        ("sigma_sc = 1e-7", "sigma_sc = [1e-7]", "noise.sigma_sc", "a number", "array"),
    ],
)
def test_wrong_types(tmp_path, old, new, field, expected, given):
    text = MINIMAL_TOML.replace(old, new)
    path = write(tmp_path, text)
    with pytest.raises(ScenarioTypeError, match=f"{re.escape(field)} must be {expected}.*, got {given}") as info:
        load_scenario(path)
    err = info.value
    assert isinstance(err, TypeError) and isinstance(err, ScenarioError)
    assert err.field == field and err.file == str(path) and str(path) in str(err)
    assert err.line == line_of(text, new.splitlines()[-1])


def test_wrong_structure_types(tmp_path):
    with pytest.raises(ScenarioTypeError, match="noise must be a table"):
        load_scenario(write(tmp_path, 'noise = 3\n' + MINIMAL_TOML.split("[noise]")[1].split("\n", 4)[-1]))
    d = tomllib.loads(MINIMAL_TOML)
    d["teams"] = {"emitter": [0, 0]}
    with pytest.raises(ScenarioTypeError, match=r"teams must be an array of tables"):
        scenario_from_dict(d)
    d["teams"] = [1]
    with pytest.raises(ScenarioTypeError, match=r"teams\[0\] must be a table"):
        scenario_from_dict(d)
    with pytest.raises(ScenarioTypeError, match="a scenario must be a table"):
        scenario_from_dict([1, 2])


@pytest.mark.parametrize(
    "old, new, field, match",
    [
        ("hard_radius = 8000", "hard_radius = -5", "teams[1].hard_radius", re.escape("teams[1].hard_radius must be > 0, got -5.0")),
        ("hard_radius = 8000", "hard_radius_km = -5", "teams[1].hard_radius_km", r"teams\[1\]\.hard_radius must be > 0, got -5000\.0 .*given as teams\[1\]\.hard_radius_km"),
        ('sensors = "dynamic"', 'sensors = ["TDOA", "AOA"]', "teams[1].sensors", r"teams\[1\]\.sensors: a single TDOA UAV"),
        ("beta = 8", "beta = -8", "teams[1].beta", r"teams\[1\]\.beta must be >= 0"),
        ("kappa = 500", "kappa = -1", "threats[0].kappa", r"threats\[0\]\.kappa must be > 0"),
        ("kappa = 500", "kappa = nan", "threats[0].kappa", r"threats\[0\]\.kappa must be finite"),
        ("sigma_sc = 1e-7", "sigma_sc = 1e-7\ngamma = 2.5", "noise.gamma", r"noise\.gamma must satisfy 0 <= gamma < 2"),
        ("speed = 30", "speed = -30", "speed", "speed must be > 0"),
        ("speed = 30", 'speed = 30\ninformation = "always"', "information", "information must be one of"),
        ("initial_guess = [18000, 31000]", "initial_guess = [20000, 30000]", "teams[1].initial_guess", r"teams\[1\]\.initial_guess .* coincides"),
        ("uav_positions = [[0, -10000], [2000, -10000]]", "uav_positions = [[30000, 0], [2000, -10000]]", "teams[1].uav_positions",
         r"teams\[1\]\.uav_positions\[0\] .* duplicates teams\[0\]\.uav_positions\[0\]"),
        ("uav_positions = [[0, -10000], [2000, -10000]]", "uav_positions = []", "teams[1].uav_positions", "empty team"),
        ("uav_positions = [[0, -10000], [2000, -10000]]", "uav_positions = [[0, -10000, 1], [2000, -10000]]", "teams[1].uav_positions[0]", "must be a point"),
        ("initial_guess = [1000, -500]", "initial_guess = [28000, 0]", "teams[0].uav_positions", r"teams\[0\]\.uav_positions\[0\] .* inside the team's hard_radius"),
    ],
)
def test_invalid_values_are_located(tmp_path, old, new, field, match):
    text = MINIMAL_TOML.replace(old, new)
    assert text != MINIMAL_TOML
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError, match=match) as info:
        load_scenario(path)
    err = info.value
    assert err.field == field and err.file == str(path)
    key = field.split(".")[-1].split("[")[0]
    lines = [n for n, line in enumerate(text.splitlines(), start=1) if line.startswith(key + " ")]
    assert err.line in lines


# Values that are finite on their own but cannot give finite results: refused at loading,
# naming the key (issue 13, defect 3).
NON_FINITE_RESULTS = [
    (lambda: make_scenario(speed=1e308), "speed", r"speed \* dt .*step length.* <= 1e\+09 m"),
    (lambda: make_scenario(speed=2e6, dt=1e3), "speed", r"speed \* dt .*<= 1e\+09 m .*got 2e\+09 m"),
    (lambda: make_scenario(dt=1e300, speed=1e-300), "dt", r"dt must be <= 1e\+09 s"),
    (lambda: make_scenario(turn_rate_deg=1e-300), "turn_rate_deg", r"turn_rate_deg .*turn radius"),
    (lambda: make_scenario(turn_rate_deg=400.0), "turn_rate_deg", r"turn_rate_deg \* dt .*<= 180"),
    (lambda: make_scenario(clearance=1e300), "clearance", r"clearance must be <= 1e\+09"),
    (lambda: make_team(emitter=[-1e300, 0.0]), "emitter", r"emitter must lie within 1e\+09 m"),
    (lambda: make_team(initial_guess=[0.0, 5e9]), "initial_guess", r"initial_guess must lie within"),
    (lambda: make_team(uav_positions=[[30e3, 0.0], [30e3, 2e15], [31e3, 1e3]]), "uav_positions", r"uav_positions must lie within .*index \(1, 1\)"),
    (lambda: make_team(hard_radius=1e300), "hard_radius", r"hard_radius must be <= 1e\+09 m"),
    (lambda: make_team(beta=1e308), "beta", r"beta must be <= 1e\+06"),
    (lambda: Threat([2e12, 0.0], 500.0), "center", r"center must lie within"),
    (lambda: Threat([0.0, 0.0], 1e300), "kappa", r"kappa must be <= 1e\+09 m"),
    (lambda: NoiseModel(sigma_aoa=1e-200, sigma_tdoa=1e-3, sigma_sc=1e-7), "sigma_aoa", r"sigma_aoa must be in \[1e-30, 1e\+30\]"),
    (lambda: NoiseModel(sigma_aoa=1e-6, sigma_tdoa=1e300, sigma_sc=1e-7), "sigma_tdoa", r"sigma_tdoa must be in"),
    (lambda: NoiseModel(sigma_aoa=1e-6, sigma_tdoa=1e-3, sigma_sc=1e-300), "sigma_sc", r"sigma_sc must be in"),
    (lambda: NoiseModel(sigma_aoa=1e-6, sigma_tdoa=1e-3, sigma_sc=1e-7, scan_rate=1e200), "scan_rate", r"scan_rate must be in"),
    (lambda: NOISE.scaled(1e40), "sigma", r"sigma_\w+ must be in"),
]


@pytest.mark.parametrize("build, key, match", NON_FINITE_RESULTS, ids=[f"{k}-{i}" for i, (_, k, _m) in enumerate(NON_FINITE_RESULTS)])
def test_values_that_cannot_give_finite_results_are_refused(build, key, match):
    with pytest.raises(ValueError, match=match) as info:
        build()
    assert str(info.value).startswith(key)


@pytest.mark.parametrize(
    "old, new, field",
    [
        ("speed = 30", "speed = 1e308", "speed"),
        ("speed = 30", "speed = 3e7\ndt = 100", "speed"),
        ("emitter = [20000, 30000]", "emitter_km = [20000, 3e10]", "teams[1].emitter_km"),
        ("sigma_aoa = 1e-6", "sigma_aoa_deg = 1e-200", "noise.sigma_aoa_deg"),
        ("kappa = 500", "kappa_km = 1e297", "threats[0].kappa_km"),
        ("hard_radius = 8000", "hard_radius = 1e300", "teams[1].hard_radius"),
    ],
)
def test_values_that_cannot_give_finite_results_are_located_in_files(tmp_path, old, new, field):
    text = MINIMAL_TOML.replace(old, new)
    assert text != MINIMAL_TOML
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    assert info.value.field == field, str(info.value)
    assert info.value.line == text[: text.index(new)].count("\n") + 1


def test_missing_keys(tmp_path):
    text = MINIMAL_TOML.replace('emitter = [20000, 30000]\n', "")
    with pytest.raises(ScenarioError, match="missing required key 'emitter' in teams\\[1\\]: give emitter \\(m\\) or emitter_km \\(km\\)") as info:
        load_scenario(write(tmp_path, text))
    assert info.value.field == "teams[1].emitter"
    assert info.value.line == [n for n, line in enumerate(text.splitlines(), 1) if line == "[[teams]]"][1]
    with pytest.raises(ScenarioError, match="missing required key 'sigma_sc' in noise"):
        load_scenario(write(tmp_path, MINIMAL_TOML.replace("sigma_sc = 1e-7\n", "")))
    with pytest.raises(ScenarioError, match=r"missing required table \[noise\]"):
        scenario_from_dict({"teams": []})
    with pytest.raises(ScenarioError, match=r"missing required array of tables \[\[teams\]\]"):
        scenario_from_dict({"noise": {"sigma_aoa": 1, "sigma_tdoa": 1, "sigma_sc": 1}})
    with pytest.raises(ScenarioError, match="teams must hold at least one team"):
        scenario_from_dict({"noise": {"sigma_aoa": 1, "sigma_tdoa": 1, "sigma_sc": 1}, "teams": []})


def test_toml_syntax_error_names_file_and_line(tmp_path):
    text = MINIMAL_TOML.replace("speed = 30", "speed = = 30")
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError, match="invalid TOML") as info:
        load_scenario(path)
    assert info.value.file == str(path) and str(path) in str(info.value) and info.value.line == 1
    assert isinstance(info.value.__cause__, tomllib.TOMLDecodeError)


def test_not_utf8(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b'name = "\xff"\n')
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "nope.toml")


def test_loading_never_executes_code(tmp_path):
    text = MINIMAL_TOML.replace("speed = 30", "speed = 30\nname = \"__import__('os').system('false')\"")
    assert load_scenario(write(tmp_path, text)).name == "__import__('os').system('false')"


def test_inline_tables_are_located(tmp_path):
    text = MINIMAL_TOML.split("[[threats]]")[0].replace(
        "speed = 30", "speed = 30\nthreats = [{center = [15000, 3000], kappa = -1}]"
    )
    with pytest.raises(ScenarioError, match=r"threats\[0\]\.kappa must be > 0") as info:
        load_scenario(write(tmp_path, text))
    assert info.value.line == 2


def _nested(depth: int, opener: str, closer: str, inner: str = "1") -> str:
    return opener * depth + inner + closer * depth


@pytest.mark.parametrize(
    "old, new",
    [
        ("speed = 30", "speed = 30\nextra = " + _nested(100_000, "[", "]")),  # 100 000 arrays deep, unknown key
        ("speed = 30", "speed = " + _nested(50_000, "{a = ", "}")),  # inline tables
        ("beta = 5", "beta = " + _nested(3_000, "[", "]")),  # deep enough for the checks, not the parser
        ("beta = 5", "beta = " + _nested(900, "[", "]")),
        ("speed = 30", "speed = 30\n[noise.a" + ".b" * 20_000 + "]"),  # a long dotted header
    ],
    ids=["arrays", "inline tables", "3000 under a key", "900 under a key", "dotted header"],
)
def test_deeply_nested_files_are_refused_with_one_error(tmp_path, old, new):
    text = MINIMAL_TOML.replace(old, new, 1)
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.file == str(path) and str(path) in str(info.value)
    if "=" in new.splitlines()[-1]:
        assert info.value.line == line_of(text, new.splitlines()[-1][:12])
    else:
        assert info.value.field.startswith("noise.a.b")
    assert "\n" not in str(info.value) and len(str(info.value)) < 400


def test_deeply_nested_dicts_are_refused_naming_the_key():
    d = tomllib.loads(MINIMAL_TOML)
    deep: list = [1.0]
    for _ in range(100_000):
        deep = [deep]
    d["teams"][0]["beta"] = deep
    with pytest.raises(ScenarioError, match=r"teams\[0\]\.beta") as info:
        scenario_from_dict(d, source="deep")
    assert "nested" in str(info.value) and len(str(info.value)) < 400


def test_error_pickles():
    err = ScenarioTypeError("bad", file="f.toml", field="teams[0].beta", line=7)
    copy = pickle.loads(pickle.dumps(err))
    assert type(copy) is ScenarioTypeError and str(copy) == str(err) == "f.toml, line 7: bad"
    assert (copy.file, copy.field, copy.line, copy.reason) == ("f.toml", "teams[0].beta", 7, "bad")
    assert str(ScenarioError("bad", file="f.toml")) == "f.toml: bad"


def test_dict_source_label():
    d = tomllib.loads(MINIMAL_TOML)
    d["teams"][0]["beta"] = "x"
    with pytest.raises(ScenarioTypeError, match="^my-config: teams") as info:
        scenario_from_dict(d, source="my-config")
    assert info.value.file == "my-config" and info.value.line is None


# ------------------------------------------------------------------------------------------
# round trips


def awkward_scenario() -> Scenario:
    team = make_team(
        emitter=[1 / 3, -0.0], initial_guess=[7e3 + 1e-9, 2 ** 0.5], uav_positions=[[3e4 / 7, 1e-22], [-12345.6789, 0.1 + 0.2]],
        sensors=("AOA", "AOA"), beta=0.0, hard_radius=math.pi, name='quote " back\\slash\nnewline\tä\x7f',
    )
    return Scenario(
        teams=(team, make_team(name="b", sensors=DYNAMIC)),
        threats=(),
        noise=NoiseModel(sigma_aoa=1e-9, sigma_tdoa=1 / 7, sigma_sc=5e-8, gamma=0.0, scan_rate=2.5),
        speed=33.3, dt=0.25, turn_rate_deg=7.5, clearance=1e-3, information="cumulative",
        name="round trip", description="line one\nline two # not a comment",
    )


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_round_trips(tmp_path, path):
    s = load_scenario(path)
    assert load_scenario(write(tmp_path, dump_scenario_toml(s))) == s
    assert scenario_from_dict(scenario_to_dict(s)) == s
    assert scenario_from_dict(json.loads(json.dumps(scenario_to_dict(s)))) == s


def test_awkward_round_trips(tmp_path):
    s = awkward_scenario()
    text = dump_scenario_toml(s)
    back = load_scenario(write(tmp_path, text))
    assert back == s
    assert back.teams[0].name == s.teams[0].name
    assert back.teams[0].initial_guess.tolist() == s.teams[0].initial_guess.tolist()
    assert scenario_from_dict(scenario_to_dict(s)) == s
    assert scenario_from_dict(json.loads(json.dumps(scenario_to_dict(s)))) == s
    save_scenario(s, tmp_path / "saved.toml")
    assert load_scenario(tmp_path / "saved.toml") == s


def test_to_dict_is_plain_base_units(examples):
    d = scenario_to_dict(examples["fig1e_mixed"])
    assert json.loads(json.dumps(d)) == d
    team = d["teams"][0]
    assert team["emitter"] == [0.0, 0.0] and team["hard_radius"] == 5000.0
    assert team["uav_positions"][0] == [35000.0, 19000.0] and team["sensors"] == ["SC", "SC", "AOA"]
    assert d["noise"]["sigma_aoa"] == pytest.approx(2 * math.pi * 1e-5 / 180)
    assert d["threats"][2] == {"center": [17500.0, 11500.0], "kappa": 2000.0}
    assert set(d) == {"name", "description", "speed", "dt", "turn_rate_deg", "clearance", "information", "min_separation", "noise", "teams", "threats"}
    assert not any(k.endswith(("_km", "_deg")) for k in team) and "turn_rate_deg" in d
    with pytest.raises(TypeError, match="scenario must be a Scenario"):
        scenario_to_dict({"teams": []})


def test_dump_is_valid_toml_in_base_units(examples):
    text = dump_scenario_toml(examples["fig2_dynamic"])
    data = tomllib.loads(text)
    assert data["teams"][1]["sensors"] == "dynamic"
    assert data["teams"][0]["hard_radius"] == 5000.0
    assert "_km" not in text and "_deg =" not in text.replace("turn_rate_deg =", "")
