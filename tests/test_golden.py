"""Seeded runs recorded before the closed loop was restructured give the same arrays today.

``tests/data/golden/record.py`` wrote one file per run (the scenario, the arguments and every
result array) from the code as it was before the closed loop became named stages. Myopic
runs must agree to round-off (bit-identical on the libraries they were recorded with; another
numpy build rounds a few operations differently, see ``MYOPIC_RTOL``); horizon runs
(re-recorded when the horizon planner changed by design, see ``record.py``) equal within the
solver's tolerance. The replay is paper mode: the soft factors alone, no safety layer, no zones.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parent / "data" / "golden"
_spec = importlib.util.spec_from_file_location("golden_record", GOLDEN / "record.py")
record = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(record)

FILES = sorted(GOLDEN.glob("*.npz"))
# Horizon runs: the solver stops at tol = 1e-4 on a problem in kilometres; positions agree far
# better than that in practice, and a real change moves them by metres within a few steps.
HORIZON_ATOL = {"positions": 1e-3, "headings": 1e-5, "estimates": 1e-3, "squared_error": 1e-4}


# Myopic runs: the same arithmetic, but not the same libraries everywhere. Another numpy / BLAS
# build rounds a few operations differently (measured: 2e-16 in the estimates after one step,
# 8e-11 m in the positions after 600 steps, with numpy 2.4.6 against the recording's; the
# finite-difference gradient, 3e-8 rad in a heading); a real change moves positions by metres. Discrete results (sensors, flags, statuses) stay exact.
MYOPIC_ATOL = {"positions": 1e-5, "headings": 1e-7, "estimates": 1e-6, "squared_error": 1e-9}
MYOPIC_RTOL = 1e-8


def _same(name: str, got: np.ndarray, want: np.ndarray, exact: bool) -> None:
    assert got.shape == want.shape, f"{name}: shape {got.shape} != {want.shape}"
    if got.dtype.kind in "fc" and not exact:
        atol = HORIZON_ATOL.get(name, 0.0)
        np.testing.assert_allclose(got, want, rtol=1e-7, atol=atol, equal_nan=True, err_msg=name)
    elif got.dtype.kind in "fc":
        np.testing.assert_allclose(got, want, rtol=MYOPIC_RTOL, atol=MYOPIC_ATOL.get(name, 0.0), equal_nan=True, err_msg=name)
    else:
        assert np.array_equal(got, want), f"{name} differs"


def test_every_recorded_kind_of_run_is_present():
    names = {f.stem for f in FILES}
    for stem in ("fig1a_sc_sc", "fig1d_tdoa_aoa", "fig1e_mixed", "fig2_dynamic", "fig1e_events", "fig1a_near_circles"):
        assert f"{stem}_myopic" in names and f"{stem}_horizon" in names


@pytest.mark.parametrize("path", FILES, ids=[f.stem for f in FILES])
def test_recorded_run_is_reproduced(path):
    scenario, kwargs, want, meta = record.load(path)
    result = record.run(scenario, kwargs)
    got = record.arrays_of(result)
    # Fields added since the recording (the safety layer's "unsafe") are not compared.
    assert set(want) <= set(got), set(want) - set(got)
    assert set(got) - set(want) <= {"unsafe"}, set(got) - set(want)
    exact = kwargs["mode"] == "myopic"
    for name in sorted(want):
        _same(name, got[name], want[name], exact)
    got_meta = record.metadata_of(result)
    for key, value in meta.items():
        assert got_meta.get(key) == value, key


def test_recorded_montecarlo_summary_is_reproduced():
    from planner import montecarlo
    from planner.scenario import scenario_from_dict

    doc = json.loads((GOLDEN / "montecarlo_fig1e.json").read_text())
    scenario = scenario_from_dict(record.tomllib.loads(doc["scenario_toml"]))
    # Recorded with the campaign target of its day, 10 m^2 (since issue 13 the default is 1e-3 m^2).
    target = doc["summary"]["target_area_m2"]
    summary = montecarlo(scenario, runs=4, mode="myopic", steps=200, seed=21, workers=1, keep_runs=False, figure=False, target_area=target)
    got = json.loads(json.dumps(summary.to_dict()))
    for volatile in ("wall_time_s", "versions", "backend"):
        got.pop(volatile, None)
    for row in got.get("table", []):
        row.pop("wall_time_s", None)
    # The recording numbered teams from 0 ("team0", "team1"); since issue 13 what people read
    # numbers them from 1. The mapping is mechanical: recorded "team{i}" is "team{i + 1}" now.
    want = dict(doc["summary"])
    want["final"] = {f"team{int(key[len('team'):]) + 1}": value for key, value in want["final"].items()}
    # Every recorded number is reproduced (to round-off, as the myopic runs); keys added since
    # (the CRLB against the Monte Carlo MSE, issue 13) are new figures, not changes, and are
    # left out here.
    _close(_recorded_part(got, want), want)


def _recorded_part(got, want):
    """``got`` restricted, at every level of nesting, to the keys ``want`` has."""
    if isinstance(want, dict) and isinstance(got, dict):
        return {key: _recorded_part(got[key], value) for key, value in want.items() if key in got}
    return got


def _close(got, want, where="summary"):
    """``got`` equals ``want`` at every level of nesting, numbers to round-off (``MYOPIC_RTOL``)."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), f"{where}: keys {sorted(got)} != {sorted(want)}"
        for key in want:
            _close(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: {got!r} != {want!r}"
        for i, (g, w) in enumerate(zip(got, want)):
            _close(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        assert isinstance(got, (int, float)) and (got == want or abs(got - want) <= MYOPIC_RTOL * abs(want)), f"{where}: {got!r} != {want!r}"
    else:
        assert got == want, f"{where}: {got!r} != {want!r}"
