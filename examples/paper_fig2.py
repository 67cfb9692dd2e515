"""Paper Fig. 2: joint path optimization and dynamic sensor allocation, MSE against the bounds.

Reproduces Fig. 2 of Dogancay, Hmam, Drake and Finn, "Centralized path planning for UAVs with a
heterogeneous mix of sensors" (Section VI) with ``examples/scenarios/fig2_dynamic.toml``: both
teams choose at every step, by eq. (21), the permissible sensor combination of Table I that
maximizes the determinant of the next step's Fisher information (``sigma_S = 5e-8 s``, the
other parameters as in Fig. 1).

The paper says the MSE jumps at each change of sensor combination while ``A_1sigma`` keeps
falling (the error ellipse's axes turn). This example shows what of that the project
reproduces. Its estimator uses all the measurements so far, so its MSE follows the
*cumulative* CRLB, which bends at a change but does not jump; what does jump is the
*one-step* information, the CRLB of the measurements of a single step (an estimator that
used only the current step's measurements would have that MSE). It runs ``runs`` seeded
Monte Carlo runs (:func:`planner.montecarlo`) and writes ``fig2.png``:

- the sensor each UAV reported over time (per team, the first run);
- the Monte Carlo MSE of the estimate (over all runs) with the mean cumulative ``tr CRLB``;
- the mean one-step ``tr CRLB`` (``SimulationResult.instant_crlb_trace``) and, as dots
  around each change, the MSE of an estimator of one step's measurements alone (the form
  eq. (22) is written in), which follows it;
- the mean ``A_1sigma`` (the cumulative information at the true emitter);

with dashed vertical lines in the team's colour at its changes of combination, each marked
with the ratio of the quantity over the 10 steps after the change to the 10 steps before.
It prints those ratios (and the one-step jump, the value at the change over the value just
before). Also writes ``fig2_paths.png``, the map of the first run.

Run ``python examples/paper_fig2.py --steps 4000 --runs 40 --out out/paper_fig2``.
"""

# %%
from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from models import measure
from planner import hybrid_mle, load_scenario, montecarlo
from planner.plotting import plot_allocation, plot_trajectories, save_figure, team_color

SCENARIO = Path(__file__).resolve().parent / "scenarios" / "fig2_dynamic.toml"
# Long enough for both teams to reach their hard radii (about 1200-1800 s) and settle.
DEFAULT_STEPS = 4000
DEFAULT_RUNS = 40
WINDOW = 10  # steps before and after a change over which the ratios are taken


def combination_changes(result, team: int) -> list[tuple[int, tuple[str, ...]]]:
    """``[(k, kinds), ...]``: the index where each of a team's combinations starts."""
    rows = [tuple(str(s) for s in row) for row in result.sensors[:, result.team_of_uav == team]]
    return [(k, rows[k]) for k in range(len(rows)) if k == 0 or rows[k] != rows[k - 1]]


# %% Statistics over the runs
def curves(runs) -> dict[str, np.ndarray]:
    """``(steps+1, N)`` curves over the runs: the Monte Carlo MSE and the mean bounds.

    ``mse``: mean over runs of the squared estimation error; ``crlb``: mean cumulative
    ``tr CRLB`` (the information of every measurement so far, at the true emitter);
    ``instant``: mean one-step ``tr CRLB``; ``area``: mean ``A_1sigma``.
    """
    return {
        "mse": np.mean([r.squared_error for r in runs], axis=0),
        "crlb": np.mean([r.crlb_trace for r in runs], axis=0),
        "instant": np.mean([r.instant_crlb_trace for r in runs], axis=0),
        "area": np.mean([r.area_1sigma for r in runs], axis=0),
    }


def _window_ratio(series: np.ndarray, k: int, window: int = WINDOW) -> float:
    """Mean of ``series[k : k + window]`` over the mean of ``series[k - window : k]``."""
    return float(np.mean(series[k : k + window]) / np.mean(series[k - window : k]))


def switch_ratios(runs, window: int = WINDOW, n_boot: int = 1000, seed: int = 0) -> list[dict]:
    """At every change of combination of every team (the same in every run): how each curve moves.

    Returns
    -------
    list of dict
        ``team`` (0-based), ``k``, ``before`` / ``after`` (the combinations), and for ``mse``,
        ``crlb``, ``instant``, ``area``: the ratio over ``window`` steps after / before
        (``<name>_ratio``) and the one-step jump ``value[k] / value[k - 1]`` (``<name>_jump``);
        ``mse_ratio_lo`` / ``mse_ratio_hi``: 5-95 % bootstrap interval of the MSE ratio over runs.
    """
    first = runs[0]
    for r in runs[1:]:
        for i in range(first.emitters.shape[0]):
            if [k for k, _ in combination_changes(r, i)] != [k for k, _ in combination_changes(first, i)]:
                raise ValueError(f"team {i + 1} changes its combination at different steps in different runs")
    c = curves(runs)
    errors = np.array([r.squared_error for r in runs])  # (R, T, N)
    rng = np.random.default_rng(seed)
    boot = rng.integers(0, len(runs), size=(n_boot, len(runs)))
    rows = []
    for i in range(first.emitters.shape[0]):
        changes = combination_changes(first, i)
        for (k, after), (_, before) in zip(changes[1:], changes[:-1]):
            if k < window or k + window > first.steps + 1:
                continue
            row = {"team": i, "k": k, "before": before, "after": after}
            for name, series in c.items():
                row[f"{name}_ratio"] = _window_ratio(series[:, i], k, window)
                row[f"{name}_jump"] = float(series[k, i] / series[k - 1, i])
            resampled = [_window_ratio(errors[b, :, i].mean(axis=0), k, window) for b in boot]
            row["mse_ratio_lo"], row["mse_ratio_hi"] = (float(x) for x in np.percentile(resampled, [5, 95]))
            rows.append(row)
    return rows


def one_step_errors(runs, rows, window: int = WINDOW, seed: int = 0) -> dict[tuple[int, int], np.ndarray]:
    """Squared errors of a one-step estimator around every change of combination.

    At each index ``k - window .. k + window - 1`` of every run, a fresh measurement of that
    step alone (the run's positions and allocated sensors, new seeded noise) is solved by
    :func:`planner.hybrid_mle`, started at the run's estimate of the step before: the
    estimator the paper's eq. (22) writes down for one step's measurement vectors.

    Returns
    -------
    dict
        ``(team, k) -> (runs, 2 window)`` squared errors, m^2.
    """
    rng = np.random.default_rng(seed)
    out = {}
    for row in rows:
        i, k = row["team"], row["k"]
        errors = np.empty((len(runs), 2 * window))
        for n, r in enumerate(runs):
            uavs = np.flatnonzero(r.team_of_uav == i)
            noise, emitter = r.scenario.noise, r.emitters[i]
            for j, kk in enumerate(range(k - window, k + window)):
                kinds = tuple(str(x) for x in r.sensors[kk, uavs])
                m = measure(r.positions[kk, uavs], kinds, emitter, noise, rng)
                est = hybrid_mle([m], r.estimates[kk - 1, i], noise)
                errors[n, j] = float(np.sum((est.position - emitter) ** 2))
        out[(i, k)] = errors
        mse = errors.mean(axis=0)
        row["one_step_mse_ratio"] = float(mse[window:].mean() / mse[:window].mean())
    return out


# %% The figure: allocation, MSE against the cumulative CRLB, the one-step CRLB, A_1sigma
def _mark_changes(ax, runs, rows, key: str | None) -> None:
    dt = runs[0].scenario.dt
    for row in rows:
        color = team_color(row["team"])
        ax.axvline(row["k"] * dt, color=color, lw=1.0, alpha=0.7, linestyle=(0, (4, 3)), zorder=0)
        if key is not None:
            ax.annotate(
                f"x{row[key]:.2f}", (row["k"] * dt, 0.0), xycoords=("data", "axes fraction"), xytext=(3, 4 + 13 * row["team"]),
                textcoords="offset points", fontsize="x-small", color=color,
                bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.8},
            )


def figure_2(runs, rows, one_step=None):
    first = runs[0]
    c = curves(runs)
    t = np.arange(first.steps + 1) * first.scenario.dt
    n_rows = first.positions.shape[1]
    fig, axes = plt.subplots(
        4, 1, figsize=(9.5, 12.0), sharex=True, layout="constrained", height_ratios=(0.25 * n_rows, 2.0, 2.0, 2.0)
    )
    plot_allocation(first, axes[0])
    axes[0].set_title("Fig. 2: dynamic sensor allocation (eq. 21); sensor reported by each UAV (run 1)")
    axes[0].set_xlabel("")  # the time axis is shared with the panels below
    names = [team.name or f"team {i + 1}" for i, team in enumerate(first.scenario.teams)]
    for i, name in enumerate(names):
        color = team_color(i)
        axes[1].plot(t, c["mse"][:, i], color=color, lw=1.0, label=f"{name}, Monte Carlo MSE")
        axes[1].plot(t, c["crlb"][:, i], color=color, lw=1.0, linestyle="--", label=f"{name}, tr CRLB (cumulative)")
        axes[2].plot(t, c["instant"][:, i], color=color, lw=1.0, label=f"{name}, one-step tr CRLB")
        axes[3].plot(t, c["area"][:, i], color=color, lw=1.0, label=name)
        for (team, k), errors in (one_step or {}).items():
            if team == i:
                ks = np.arange(k - errors.shape[1] // 2, k + errors.shape[1] // 2)
                label = f"{name}, MSE of a one-step estimator" if k == min(kk for tt, kk in one_step if tt == i) else None
                axes[2].plot(ks * first.scenario.dt, errors.mean(axis=0), ".", color=color, ms=3, label=label)
    axes[1].set_title(
        f"Monte Carlo MSE ({len(runs)} runs) of the estimate from all measurements so far: it does not jump\n"
        f"(x: mean over the {WINDOW} steps after a change of combination / over the {WINDOW} steps before)",
        fontsize="medium",
    )
    axes[2].set_title(
        "one-step information: the CRLB of a single step's measurements jumps\n(dots: MSE of an estimator of that step alone)",
        fontsize="medium",
    )
    axes[3].set_title(r"error-ellipse area $A_{1\sigma} = \pi/\sqrt{\det \Phi}$ (cumulative FIM at the truth)", fontsize="medium")
    for ax, label, key in zip(axes[1:], (r"MSE, tr CRLB (m$^2$)", r"tr CRLB (m$^2$)", r"$A_{1\sigma}$ (m$^2$)"), ("mse_ratio", "instant_ratio", None)):
        _mark_changes(ax, runs, rows, key)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize="small", loc="upper right", ncol=2 if ax is axes[1] else 1)
    axes[-1].set_xlabel("time (s)")
    return fig


# %%
def main(
    show: bool = True, steps: int = DEFAULT_STEPS, out_dir="out/paper_fig2", seed: int = 0, runs: int = DEFAULT_RUNS, workers: int | None = None
) -> dict:
    """Run the Monte Carlo campaign (myopic), write ``fig2.png`` and ``fig2_paths.png``, print the ratios.

    Returns
    -------
    dict
        ``files`` (the PNG paths), ``changes`` (team -> list of (k, combination), run 1),
        ``ratios`` (see :func:`switch_ratios`), ``curves`` (see :func:`curves`), ``result``
        (run 1) and ``runs``.
    """
    out = Path(out_dir)
    scenario = load_scenario(SCENARIO)
    t0 = time.perf_counter()
    summary = montecarlo(scenario, runs=runs, mode="myopic", steps=steps, seed=seed, workers=workers, keep_runs=True)
    results = list(summary.runs)
    print(f"fig2_dynamic: {runs} runs of {steps} steps in {time.perf_counter() - t0:.1f} s")
    result = results[0]
    rows = switch_ratios(results)
    one_step = one_step_errors(results, rows, seed=seed)

    files = [save_figure(figure_2(results, rows, one_step), out / "fig2.png", close=not show)]
    fig, ax = plt.subplots(figsize=(8.5, 7.0), layout="constrained")
    plot_trajectories(result, ax, show_bearings=True)
    ax.set_title("Fig. 2 scenario: paths with dynamic sensor allocation (run 1)")
    files.append(save_figure(fig, out / "fig2_paths.png", close=not show))

    dt = scenario.dt
    changes = {}
    c = curves(results)
    for i, team in enumerate(scenario.teams):
        changes[i] = combination_changes(result, i)
        history = ", ".join(f"t = {k * dt:.0f} s: {'/'.join(kinds)}" for k, kinds in changes[i])
        print(f"  {team.name or f'team {i + 1}'}: {history}")
        print(
            f"    final A_1sigma {c['area'][-1, i]:.3g} m^2, Monte Carlo MSE {c['mse'][-1, i]:.3g} m^2, "
            f"tr CRLB {c['crlb'][-1, i]:.3g} m^2 (means over {runs} runs)"
        )
    if rows:
        print(f"\nat each change of combination: mean over the {WINDOW} steps after / the {WINDOW} before (one-step jump in brackets)")
        print(
            "| team | t (s) | change | MSE, estimator of all steps (5-95 % bootstrap) | tr CRLB, cumulative | "
            "tr CRLB, one step | MSE, one-step estimator | A_1sigma |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(
                f"| {r['team'] + 1} | {r['k'] * dt:.0f} | {''.join(s[0] for s in r['before'])} -> {''.join(s[0] for s in r['after'])} | "
                f"{r['mse_ratio']:.2f} ({r['mse_ratio_lo']:.2f}-{r['mse_ratio_hi']:.2f}) | {r['crlb_ratio']:.2f} ({r['crlb_jump']:.3f}) | "
                f"{r['instant_ratio']:.2f} ({r['instant_jump']:.2f}) | {r['one_step_mse_ratio']:.2f} | {r['area_ratio']:.2f} ({r['area_jump']:.3f}) |"
            )
    for path in files:
        print(f"wrote {path}")
    if show:
        plt.show()
    return {"files": files, "changes": changes, "ratios": rows, "curves": c, "one_step": one_step, "result": result, "runs": results}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"planning steps (default {DEFAULT_STEPS})")
    parser.add_argument("--runs", type=int, default=DEFAULT_RUNS, help=f"Monte Carlo runs (default {DEFAULT_RUNS})")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: the CPUs this process may use)")
    parser.add_argument("--out", default="out/paper_fig2", help="output directory (default out/paper_fig2)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    parser.add_argument("--no-show", action="store_true", help="only write the files, open no window")
    args = parser.parse_args()
    main(show=not args.no_show, steps=args.steps, out_dir=args.out, seed=args.seed, runs=args.runs, workers=args.workers)
