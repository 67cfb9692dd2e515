"""Times to the A_1sigma levels and the horizon's gain over the myopic step (uavplan compare)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from planner import load_scenario, simulate  # noqa: E402
from planner.plotting import plot_comparison  # noqa: E402
from planner.studies.comparison import TARGET_AREAS, TargetGain, format_gain, format_gains, target_gains, time_to_target  # noqa: E402

SCENARIOS = Path(__file__).resolve().parents[1] / "examples" / "scenarios"


@pytest.fixture(scope="module")
def run():
    return simulate(load_scenario(SCENARIOS / "fig1a_sc_sc.toml"), steps=6, seed=0)


def with_areas(result, areas):
    return replace(result, area_1sigma=np.asarray(areas, dtype=float))


def test_time_to_area_is_the_first_index_at_or_below_the_level_times_dt(run):
    dt = float(run.scenario.dt)
    areas = np.array([[5e-3, 9e-3], [1e-3, 2e-3], [2e-3, 8e-4], [5e-5, 7e-4], [4e-5, 6e-4], [3e-5, 5e-4], [2e-5, 4e-4]])
    r = with_areas(run, areas)
    np.testing.assert_array_equal(r.time_to_area(1e-3), [1 * dt, 2 * dt])  # at the level counts
    np.testing.assert_array_equal(r.time_to_area(1e-4), [3 * dt, math.inf])
    np.testing.assert_array_equal(time_to_target(r, 1e-4), r.time_to_area(1e-4))


def test_target_gains_per_team_and_level(run):
    dt = float(run.scenario.dt)
    m = with_areas(run, [[1, 1], [1, 1], [1e-3, 1], [1e-3, 1], [1e-4, 1e-3], [1e-4, 1e-3], [1e-4, 1e-3]])
    h = with_areas(run, [[1, 1], [1e-3, 1], [1e-3, 1], [1e-4, 1e-3], [1e-4, 1e-3], [1e-4, 1e-3], [1e-4, 1e-4]])
    gains = target_gains({"myopic": m, "horizon": h})
    assert [(g.team, g.target_area_m2) for g in gains] == [(0, 1e-3), (0, 1e-4), (1, 1e-3), (1, 1e-4)]
    assert TARGET_AREAS == (1e-3, 1e-4)
    got = {(g.team, g.target_area_m2): (g.base_s, g.other_s, g.gain, g.no_later) for g in gains}
    assert got[(0, 1e-3)] == (2 * dt, 1 * dt, 0.5, True)
    assert got[(0, 1e-4)] == (4 * dt, 3 * dt, 0.25, True)
    assert got[(1, 1e-3)][:3] == (4 * dt, 3 * dt, 0.25)
    base_s, other_s, gain, no_later = got[(1, 1e-4)]
    assert base_s == math.inf and other_s == 6 * dt and gain == math.inf and no_later
    # the other way round: only the base reaches team 2's 1e-4
    back = {(g.team, g.target_area_m2): g for g in target_gains({"myopic": h, "horizon": m})}
    assert back[(1, 1e-4)].gain == -math.inf and not back[(1, 1e-4)].no_later
    assert back[(0, 1e-3)].gain == pytest.approx(-1.0) and not back[(0, 1e-3)].no_later
    table = format_gains(gains, ["north", "south"])
    assert "north" in table and "+50.0 %" in table and "horizon only" in table, table
    with pytest.raises(ValueError, match="horizon"):
        target_gains({"myopic": m})
    with pytest.raises(TypeError, match="results"):
        target_gains([m, h])


def test_gain_formats_and_neither_reached():
    g = TargetGain(team=0, target_area_m2=1e-4, base="myopic", other="horizon", base_s=math.inf, other_s=math.inf)
    assert math.isnan(g.gain) and g.no_later and format_gain(g.gain) == "-"
    assert format_gain(-0.04) == "-4.0 %" and format_gain(0.123) == "+12.3 %"


def test_plot_comparison_marks_the_targets_and_writes_the_gains(run):
    m = with_areas(run, np.geomspace(1e-2, 1e-5, run.steps + 1)[:, None].repeat(2, axis=1))
    h = with_areas(run, np.geomspace(1e-2, 1e-6, run.steps + 1)[:, None].repeat(2, axis=1))
    fig = plot_comparison({"myopic": m, "horizon": h}, targets=(1e-3, 1e-4))
    area = fig.axes[-1]
    levels = sorted({float(line.get_ydata()[0]) for line in area.get_lines() if line.get_linestyle() == ":"})
    assert levels == [1e-4, 1e-3]
    text = "\n".join(t.get_text() for t in area.texts)
    assert "time to A_1sigma = 0.001 / 0.0001 m^2" in text and "against myopic" in text, text
    # crossing markers: one per run, level and team
    markers = [line for line in area.get_lines() if line.get_marker() not in (None, "None", "")]
    assert len(markers) == 2 * 2 * 2


def test_solver_time_label_names_the_solver_used(run):
    # The horizon solver's time is labelled with the solver of the run and its own limit:
    # fatrop (the default) has no wall-time limit, only max_iter; IPOPT stops at max_wall_time.
    from planner.studies.comparison import FATROP_MAX_ITER, IPOPT_LIMIT_MS, compare_results, format_table, planning_times, solver_time_label

    assert solver_time_label("fatrop") == f"max fatrop time [ms] (no time limit; max_iter {FATROP_MAX_ITER:g})"
    assert solver_time_label("ipopt") == f"max IPOPT time [ms] (IPOPT's limit: {IPOPT_LIMIT_MS:g})"
    for solver in ("fatrop", "ipopt"):
        horizon = replace(run, metadata={**run.metadata, "mode": "horizon", "solver": solver})
        results = {"myopic": run, "horizon": horizon}
        times = planning_times(results)
        assert times["myopic"].solver is None and times["horizon"].solver == solver
        table = format_table(compare_results(results), planning=times)
        assert solver_time_label(solver) in table and solver_time_label("ipopt" if solver == "fatrop" else "fatrop") not in table
