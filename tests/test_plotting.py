"""planner.plotting: every figure on small closed-loop runs, the files it writes, its helpers."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import to_hex, to_rgba  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402
from PIL import Image, ImageSequence  # noqa: E402

from models import hybrid_fim  # noqa: E402
from planner import load_scenario, simulate  # noqa: E402
from planner.plotting import (  # noqa: E402
    SENSOR_STYLE,
    TEAM_COLORS,
    angular_separations,
    animate_trajectories,
    auto_ellipse_scale,
    closest_approach,
    cumulative_fim,
    error_ellipse,
    mean_angular_separations,
    mean_bearings,
    plot_allocation,
    plot_comparison,
    plot_metrics,
    plot_trajectories,
    save_figure,
    threat_clearances,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "examples" / "scenarios"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
STEPS = 30


@pytest.fixture(scope="module")
def mixed():
    """Team 1 SC, SC, AOA; team 2 TDOA, TDOA, AOA: all three kinds on one map."""
    return simulate(load_scenario(SCENARIOS / "fig1e_mixed.toml"), steps=STEPS, seed=0)


@pytest.fixture(scope="module")
def dynamic():
    """Both teams allocate their sensors every step (eq. 21); long enough to switch once."""
    return simulate(load_scenario(SCENARIOS / "fig2_dynamic.toml"), steps=600, seed=0)


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def markers_of(ax: Axes) -> list:
    """Lines drawn as single markers (no connecting line)."""
    return [ln for ln in ax.get_lines() if ln.get_linestyle() in ("None", "none", "") and len(ln.get_xdata()) == 1]


def same_color(a, b) -> bool:
    return np.allclose(to_rgba(a), to_rgba(b))


# --------------------------------------------------------------------------------------------
# style


def test_one_distinct_style_per_sensor_kind():
    assert set(SENSOR_STYLE) == {"AOA", "TDOA", "SC"}
    colors = [to_hex(s["color"]) for s in SENSOR_STYLE.values()]
    markers = [s["marker"] for s in SENSOR_STYLE.values()]
    assert len(set(colors)) == 3 and len(set(markers)) == 3
    # team path colours never look like a sensor colour
    assert not set(colors) & {to_hex(c) for c in TEAM_COLORS}


# --------------------------------------------------------------------------------------------
# trajectories


def test_plot_trajectories_draws_a_labelled_equal_aspect_map(mixed):
    ax = plot_trajectories(mixed)
    assert isinstance(ax, Axes)
    assert ax.get_aspect() == 1.0
    assert "km" in ax.get_xlabel() and "km" in ax.get_ylabel()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "true emitter" in labels
    assert any(r"\times" in l and "10^" in l and "ellipse" in l for l in labels)  # the magnification is stated
    # one path per UAV in its team's colour
    paths = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == STEPS + 1]
    assert len(paths) == mixed.positions.shape[1]
    for ln in paths:
        u = int(np.flatnonzero(np.isclose(mixed.positions[:, :, 0] / 1e3, ln.get_xdata()[:, None]).all(axis=0))[0])
        assert same_color(ln.get_color(), TEAM_COLORS[mixed.team_of_uav[u]])
    # the map shows all of the run (km)
    x0, x1 = ax.get_xlim()
    assert x0 <= mixed.positions[..., 0].min() / 1e3 and x1 >= mixed.positions[..., 0].max() / 1e3


def test_final_positions_carry_the_style_of_the_last_sensor(mixed):
    ax = plot_trajectories(mixed, legend=False)
    final = mixed.positions[-1] / 1e3
    for u, kind in enumerate(mixed.sensors[-1]):
        style = SENSOR_STYLE[str(kind)]
        hits = [
            m
            for m in markers_of(ax)
            if np.allclose([m.get_xdata()[0], m.get_ydata()[0]], final[u]) and m.get_marker() == style["marker"]
        ]
        assert hits and same_color(hits[0].get_markerfacecolor(), style["color"])
    # and the legend uses the same styles
    ax = plot_trajectories(mixed)
    legend = ax.get_legend()
    for handle, text in zip(legend.legend_handles, legend.get_texts()):
        for kind, style in SENSOR_STYLE.items():
            if text.get_text().endswith(f", {kind}"):
                assert handle.get_marker() == style["marker"] and same_color(handle.get_markerfacecolor(), style["color"])


def test_zoom_steps_and_teams(mixed):
    ax = plot_trajectories(mixed, zoom=(30, 40, 10, 20), steps=slice(5, 20), teams=[0])
    assert ax.get_xlim() == (30, 40) and ax.get_ylim() == (10, 20)
    paths = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == 15]
    assert len(paths) == 3  # team 1 only, indices 5..19
    np.testing.assert_allclose(paths[0].get_xdata(), mixed.positions[5:20, 0, 0] / 1e3)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "start of window (t = 5 s)" in labels
    assert "true emitter" not in labels  # both emitters are outside the zoom
    ax = plot_trajectories(mixed, steps=10, show_estimates=False, show_ellipses=False, legend="upper left")
    n_threats = len(mixed.scenario.threats)
    assert all(len(ln.get_xdata()) in (1, 2, 11, n_threats) for ln in ax.get_lines())
    assert not [p for p in ax.patches if type(p) is Ellipse]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"zoom": (1, 0, 0, 1)}, "zoom"),
        ({"zoom": (0, 1, 0)}, "zoom"),
        ({"steps": STEPS + 1}, "steps"),
        ({"steps": slice(5, 5)}, "steps"),
        ({"teams": [2]}, "teams"),
    ],
)
def test_plot_trajectories_rejects_bad_arguments(mixed, kwargs, match):
    with pytest.raises(ValueError, match=match):
        plot_trajectories(mixed, **kwargs)


def test_a_result_without_scenario_needs_one(mixed):
    bare = dataclasses.replace(mixed, scenario=None)
    with pytest.raises(ValueError, match="scenario"):
        plot_trajectories(bare)
    assert isinstance(plot_trajectories(bare, scenario=mixed.scenario), Axes)


# --------------------------------------------------------------------------------------------
# information and error ellipses


@pytest.mark.parametrize("fixture", ["mixed", "dynamic"])
def test_cumulative_fim_is_the_sum_of_per_step_fims(fixture, request):
    result = request.getfixturevalue(fixture)
    noise = result.scenario.noise
    for team in range(2):
        uavs = result.team_of_uav == team
        k = result.steps // 2
        expected = sum(
            hybrid_fim(result.positions[j, uavs], tuple(result.sensors[j, uavs]), result.emitters[team], noise)
            for j in range(k + 1)
        )
        F = cumulative_fim(result, team, k)
        np.testing.assert_allclose(F, expected, rtol=1e-10)
        # and agrees with what the simulation recorded
        F_end = cumulative_fim(result, team)
        assert math.pi / math.sqrt(np.linalg.det(F_end)) == pytest.approx(result.area_1sigma[-1, team], rel=1e-8)
        assert np.trace(np.linalg.inv(F_end)) == pytest.approx(result.crlb_trace[-1, team], rel=1e-8)


def test_error_ellipse_recovers_a_known_ellipse():
    a, b, angle = 300.0, 40.0, math.radians(35.0)
    R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    crlb = R @ np.diag([a**2, b**2]) @ R.T
    got_a, got_b, got_angle = error_ellipse(np.linalg.inv(crlb), scale=10.0)
    assert got_a == pytest.approx(10 * a) and got_b == pytest.approx(10 * b)
    assert got_angle == pytest.approx(angle)
    assert math.pi * got_a * got_b == pytest.approx(math.pi * math.sqrt(np.linalg.det(crlb)) * 100.0)
    with pytest.raises(ValueError, match="positive definite"):
        error_ellipse(np.diag([1.0, 0.0]))
    with pytest.raises(ValueError, match="scale"):
        error_ellipse(np.eye(2), scale=0.0)


def test_drawn_ellipses_have_the_stated_magnified_area(mixed):
    scale = 2.0e4
    ax = plot_trajectories(mixed, ellipse_scale=scale)
    ellipses = [p for p in ax.patches if type(p) is Ellipse]
    assert len(ellipses) == 2
    for team, patch in enumerate(ellipses):
        crlb = np.linalg.inv(cumulative_fim(mixed, team))
        area_km2 = math.pi * patch.width * patch.height / 4.0
        expected = math.pi * math.sqrt(np.linalg.det(crlb)) * scale**2 / 1e6
        assert area_km2 == pytest.approx(expected, rel=1e-9)
        assert area_km2 == pytest.approx(mixed.area_1sigma[-1, team] * scale**2 / 1e6, rel=1e-8)
        np.testing.assert_allclose(patch.center, mixed.estimates[-1, team] / 1e3)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(r"\times 2 \cdot 10^{4}" in l for l in labels)


@pytest.mark.parametrize("semi_major", [1.3e-3, 2.06e-3, 7.0e-4, 0.9, 3.0])
def test_auto_ellipse_scale_is_a_round_factor_that_fits(semi_major):
    scale = auto_ellipse_scale(semi_major, 1600.0)
    exponent = math.floor(math.log10(scale) + 1e-12)
    assert round(scale / 10**exponent, 9) in (1.0, 2.0, 5.0)
    assert 1600.0 / 2.5 < semi_major * scale <= 1600.0
    assert auto_ellipse_scale(5e3, 1600.0) == 1.0
    assert auto_ellipse_scale(math.inf, 1600.0) == 1.0


# --------------------------------------------------------------------------------------------
# geometry helpers


def with_positions(result, k, team, bearings_deg, radius=5e3):
    P = result.positions.copy()
    uavs = np.flatnonzero(result.team_of_uav == team)
    th = np.radians(bearings_deg)
    P[k, uavs] = result.emitters[team] + radius * np.column_stack([np.cos(th), np.sin(th)])
    return dataclasses.replace(result, positions=P)


@pytest.mark.parametrize(
    "bearings, gaps",
    [((10, 130, 250), (120, 120, 120)), ((350, 50, 110), (60, 60, 240)), ((0, 90, 180), (90, 90, 180))],
)
def test_angular_separations(mixed, bearings, gaps):
    result = with_positions(mixed, -1, 1, bearings, radius=8e3)
    got = angular_separations(result, 1)
    np.testing.assert_allclose(got, gaps, atol=1e-9)
    assert got.sum() == pytest.approx(360.0)
    # index k is honoured; other indices are untouched
    result = with_positions(mixed, 3, 0, bearings)
    np.testing.assert_allclose(angular_separations(result, 0, 3), gaps, atol=1e-9)
    with pytest.raises(ValueError, match="k must"):
        angular_separations(result, 0, STEPS + 1)


def swinging(result, team, stations_deg, swing_deg, radius=5e3):
    """Every index of ``result``: the team's UAVs swing sinusoidally about their stations, out of phase."""
    P = result.positions.copy()
    n = P.shape[0]
    uavs = np.flatnonzero(result.team_of_uav == team)
    phase = 2 * np.pi * np.arange(n)[:, None] / n + 2 * np.pi * np.arange(uavs.size)[None, :] / uavs.size
    th = np.radians(np.asarray(stations_deg)[None, :] + swing_deg * np.sin(phase))
    P[:, uavs] = result.emitters[team] + radius * np.stack([np.cos(th), np.sin(th)], axis=-1)
    return dataclasses.replace(result, positions=P)


def test_mean_geometry_is_unbiased_where_sorted_gaps_are_not(mixed):
    result = swinging(mixed, 0, (350.0, 110.0, 230.0), 10.0)
    everything = slice(None)
    bearings, spread = mean_bearings(result, 0, everything)
    np.testing.assert_allclose(bearings, (350.0, 110.0, 230.0), atol=1e-9)
    # a sinusoid of amplitude 10 has a standard deviation of 10 / sqrt(2) degrees
    np.testing.assert_allclose(spread, 10.0 / math.sqrt(2.0), rtol=0.02)
    np.testing.assert_allclose(mean_angular_separations(result, 0, everything), 120.0, atol=1e-9)
    sorted_mean = np.mean([angular_separations(result, 0, k) for k in range(STEPS + 1)], axis=0)
    assert sorted_mean[0] < 110.0 and sorted_mean[2] > 130.0  # the bias of sorting first
    # the default window is the last quarter of the run; a steady team gives its stations
    steady = swinging(mixed, 1, (0.0, 90.0, 180.0), 0.0, radius=8e3)
    np.testing.assert_allclose(mean_angular_separations(steady, 1), (90.0, 90.0, 180.0), atol=1e-9)
    np.testing.assert_allclose(mean_bearings(steady, 1)[1], 0.0, atol=1e-5)
    with pytest.raises(ValueError, match="teams must"):
        mean_bearings(result, 2)


def test_threat_clearances_match_brute_force(mixed):
    threats = mixed.scenario.threats
    P = mixed.positions.copy()
    P[9, 4] = np.asarray(threats[1].center) + [300.0, -400.0]  # 500 m from threat 2
    result = dataclasses.replace(mixed, positions=P)
    got = threat_clearances(result)
    assert len(got) == len(threats)
    assert got[1]["k"] == 9 and got[1]["uav"] == 4 and got[1]["team"] == 1
    assert got[1]["distance"] == pytest.approx(500.0) and got[1]["ratio"] == pytest.approx(500.0 / threats[1].kappa)
    for row, threat in zip(threat_clearances(mixed), threats):
        best = np.linalg.norm(mixed.positions - threat.center, axis=-1).min()
        assert row["distance"] == pytest.approx(best) and row["kappa"] == threat.kappa
    with pytest.raises(ValueError, match="scenario is needed"):
        threat_clearances(dataclasses.replace(mixed, scenario=None))


def test_closest_approach_matches_brute_force(mixed):
    P = mixed.positions.copy()
    P[17, 4] = P[17, 1] + [30.0, 40.0]  # team 2's UAV 2, 50 m from team 1's UAV 2
    result = dataclasses.replace(mixed, positions=P)
    near = closest_approach(result)
    assert near["k"] == 17 and near["uavs"] == (1, 4) and near["distance"] == pytest.approx(50.0)
    np.testing.assert_allclose(near["midpoint"], P[17, 1] + [15.0, 20.0])
    best = min(
        np.hypot(*(mixed.positions[k, u] - mixed.positions[k, v]))
        for k in range(STEPS + 1)
        for u in range(3)
        for v in range(3, 6)
    )
    assert closest_approach(mixed, teams=(0, 1))["distance"] == pytest.approx(best)
    with pytest.raises(ValueError, match="two different teams"):
        closest_approach(mixed, teams=(1, 1))


# --------------------------------------------------------------------------------------------
# metrics, allocation, comparison


def test_plot_metrics(mixed):
    axes = plot_metrics(mixed)
    assert axes.shape == (3,) and all(isinstance(a, Axes) for a in axes)
    assert all(a.get_yscale() == "log" and "m$^2$" in a.get_ylabel() for a in axes)
    assert axes[-1].get_xlabel() == "time (s)"
    np.testing.assert_allclose(axes[0].get_lines()[0].get_ydata(), mixed.area_1sigma[:, 0])
    axes = plot_metrics(mixed, metrics=("squared_error", "area_1sigma"), teams=[1])
    assert len(axes) == 2
    np.testing.assert_allclose(axes[0].get_lines()[0].get_ydata(), mixed.squared_error[:, 1])
    with pytest.raises(ValueError, match="metrics"):
        plot_metrics(mixed, metrics=("mse",))
    with pytest.raises(ValueError, match="axes"):
        plot_metrics(mixed, axes=[plt.gca()])


def bars_of(ax: Axes):
    """(row centre, colour, total length) of every broken_barh collection."""
    out = []
    for coll in ax.collections:
        for path, color in zip(coll.get_paths(), np.broadcast_to(coll.get_facecolor(), (len(coll.get_paths()), 4))):
            v = path.vertices
            out.append((round(float(v[:, 1].mean())), to_hex(color), float(v[:, 0].max() - v[:, 0].min())))
    return out


def test_plot_allocation_uses_the_sensor_colours(dynamic):
    ax = plot_allocation(dynamic)
    assert isinstance(ax, Axes)
    assert len(ax.get_yticks()) == 6  # both teams are dynamic
    bars = bars_of(ax)
    sensor_colors = {to_hex(s["color"]): k for k, s in SENSOR_STYLE.items()}
    assert {c for _, c, _ in bars} <= set(sensor_colors)
    duration = (dynamic.steps + 1) * dynamic.scenario.dt
    for row in range(6):
        assert sum(length for r, _, length in bars if r == row) == pytest.approx(duration)
        # the colour of each bar is the sensor reported then
        reported = {to_hex(SENSOR_STYLE[str(k)]["color"]) for k in dynamic.sensors[:, row]}
        assert {c for r, c, _ in bars if r == row} == reported
    assert {t.get_text() for t in ax.get_legend().get_texts()} <= set(SENSOR_STYLE)


def test_plot_allocation_of_fixed_teams_shows_every_team(mixed):
    ax = plot_allocation(mixed)
    assert len(ax.get_yticks()) == 6
    assert len({c for _, c, _ in bars_of(ax)}) == 3


def test_plot_comparison(mixed):
    other = simulate(mixed.scenario, steps=STEPS, seed=1)
    fig = plot_comparison({"seed 0": mixed, "seed 1": other})
    assert isinstance(fig, Figure)
    maps, area = fig.axes[:2], fig.axes[2]
    assert [a.get_title() for a in maps] == ["seed 0: myopic, seed 0", "seed 1: myopic, seed 1"]
    assert area.get_yscale() == "log" and len(area.get_lines()) == 4  # 2 runs x 2 teams
    # one ellipse magnification for both panels
    scales = {next(t.get_text() for t in a.get_legend().get_texts() if "ellipse" in t.get_text()) for a in maps if a.get_legend()}
    assert len(scales) == 1
    with pytest.raises(ValueError, match="results"):
        plot_comparison({})


# --------------------------------------------------------------------------------------------
# files


def test_save_figure_writes_a_real_png_atomically(mixed, tmp_path):
    ax = plot_trajectories(mixed)
    target = tmp_path / "sub" / "map.png"
    assert save_figure(ax, target, dpi=100) == target
    assert target.read_bytes()[:8] == PNG_SIGNATURE
    with Image.open(target) as im:
        assert im.format == "PNG" and im.width > 400 and im.height > 300
    image = matplotlib.image.imread(target)
    assert image.ndim == 3 and image.std() > 0.05  # not a blank canvas
    assert not plt.fignum_exists(ax.figure.number)
    assert sorted(p.name for p in target.parent.iterdir()) == ["map.png"]  # no temporary left


def test_save_figure_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "fig.notaformat"
    target.write_text("old")
    fig, _ = plt.subplots()
    with pytest.raises(ValueError):
        save_figure(fig, target)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.notaformat"]
    with pytest.raises(ValueError, match="suffix"):
        save_figure(fig, tmp_path / "nosuffix")
    with pytest.raises(TypeError, match="Figure"):
        save_figure("figure", tmp_path / "x.png")


def test_animation_has_the_requested_frames(mixed, tmp_path):
    target = tmp_path / "run.gif"
    assert animate_trajectories(mixed, target, frames=7, fps=5) == target
    with Image.open(target) as im:
        assert im.format == "GIF" and im.width >= 300
        assert sum(1 for _ in ImageSequence.Iterator(im)) == 7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif"]
    # never more frames than time indices
    animate_trajectories(mixed, target, frames=1000, dpi=40)
    with Image.open(target) as im:
        assert sum(1 for _ in ImageSequence.Iterator(im)) == STEPS + 1
    with pytest.raises(ValueError, match="frames"):
        animate_trajectories(mixed, target, frames=0)
    with pytest.raises(ValueError, match="gif"):
        animate_trajectories(mixed, tmp_path / "run.mp4")


def test_cumulative_fim_counts_only_the_uavs_that_measured():
    """With a lost UAV and a dropout, the ellipse's information still equals result.area_1sigma."""
    from planner.events import SensorDropout, UavLost

    scenario = load_scenario(SCENARIOS / "fig1e_mixed.toml").replace(events=(UavLost(step=20, uav=1), SensorDropout(uav=4, start=5, stop=15)))
    result = simulate(scenario, steps=40, seed=0)
    assert not result.measured.all()
    for team in range(2):
        F = cumulative_fim(result, team)
        assert np.pi / np.sqrt(np.linalg.det(F)) == pytest.approx(result.area_1sigma[-1, team], rel=1e-9)


# --------------------------------------------------------------------------------------------
# titles that say what was run; nothing to plot said so (issue 13, defect 16)


def titles_of(fig: Figure) -> str:
    texts = [a.get_title() for a in fig.axes]
    if fig._suptitle is not None:
        texts.append(fig._suptitle.get_text())
    return " | ".join(texts)


def test_every_figure_names_scenario_mode_and_seed(mixed, dynamic, tmp_path, monkeypatch):
    from matplotlib.animation import PillowWriter

    from planner.montecarlo import montecarlo
    from planner.plotting import plot_montecarlo

    horizon = simulate(mixed.scenario, steps=3, mode="horizon", horizon=3, seed=7)
    for result in (mixed, horizon):
        mode, seed = result.metadata["mode"], result.metadata["seed"]
        for drawn in (plot_trajectories(result).figure, plot_metrics(result)[0].figure):
            text = titles_of(drawn)
            assert "fig1e_mixed" in text and mode in text and f"seed {seed}" in text, text
    from planner.plotting import plot_safety

    text = titles_of(plot_safety(mixed)[0].figure)
    assert "fig1e_mixed" in text and "myopic" in text and "seed 0" in text, text
    text = titles_of(plot_allocation(dynamic).figure)
    assert "fig2_dynamic" in text and "myopic" in text and "seed 0" in text, text
    text = titles_of(plot_comparison({"myopic": mixed, "horizon": horizon}))
    assert "fig1e_mixed" in text and "myopic, seed 0" in text and "horizon, seed 7" in text, text
    summary = montecarlo(mixed.scenario, runs=2, steps=2, seed=5, workers=1)
    text = titles_of(plot_montecarlo(summary)[0].figure)
    assert "fig1e_mixed" in text and "myopic" in text and "seed 5" in text and "2 runs" in text, text
    frames = []
    grab = PillowWriter.grab_frame
    monkeypatch.setattr(PillowWriter, "grab_frame", lambda self, **kw: (frames.append(titles_of(self.fig)), grab(self, **kw)))
    animate_trajectories(mixed, tmp_path / "a.gif", frames=2)
    assert frames and all("fig1e_mixed" in t and "myopic" in t and "seed 0" in t for t in frames), frames


@pytest.mark.parametrize("name", ["fig1e_mixed.toml", "fig2_dynamic.toml"])
def test_a_run_of_zero_steps_says_there_is_nothing_to_plot(name):
    result = simulate(load_scenario(SCENARIOS / name), steps=0)
    axes = plot_metrics(result)
    for a in axes:
        assert not a.get_lines(), "a single time index draws no curve"
        assert any("nothing to plot" in t.get_text() for t in a.texts), [t.get_text() for t in a.texts]
    fig = plot_comparison({"myopic": result, "again": result})
    assert any("nothing to plot" in t.get_text() for t in fig.axes[-1].texts)
