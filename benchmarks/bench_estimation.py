"""Per-update cost of the incremental hybrid MLE against the number of stored measurements.

Runs a synthetic closed loop (three UAVs closing on an emitter from 20 km, then circling
it at 8 km; one measurement record per step), times every ``HybridMLE.add`` + ``update``,
and at k = 10, 100, 1000, 10000 compares the estimate with the batch :func:`hybrid_mle`
over the same records and covariance points.

Usage::

    .venv/bin/python benchmarks/bench_estimation.py [--steps 10000] [--noise-scale 1]
        [--sensors AOA,AOA,AOA | dynamic]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from models import NoiseModel, measure
from planner.estimation import HybridMLE, hybrid_mle

PAPER = dict(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7)
COMBOS = [("AOA",) * 3, ("TDOA",) * 3, ("SC",) * 3, ("SC", "SC", "AOA"), ("TDOA", "AOA", "TDOA")]


def uav_positions(k: int, emitter: np.ndarray) -> np.ndarray:
    """Three UAVs at 30 m/s: inbound from 20 km, then circling the emitter at 8 km."""
    t = float(k)
    radius = max(8e3, 20e3 - 30.0 * t)
    phase = np.array([0.0, 2.2, 4.1]) + (30.0 / 8e3) * max(0.0, t - 400.0)
    return emitter + radius * np.column_stack([np.cos(phase), np.sin(phase)])


def main(steps: int = 10000, noise_scale: float = 1.0, sensors: str = "AOA,AOA,AOA", seed: int = 0) -> dict:
    noise = NoiseModel(**PAPER).scaled(noise_scale)
    emitter = np.array([1.0e3, -2.0e3])
    rng = np.random.default_rng(seed)
    guess = emitter + [1500.0, 1200.0]
    mle = HybridMLE(noise, guess)
    checkpoints = [k for k in (10, 100, 1000, 10000, steps) if k <= steps]
    times = np.zeros(steps)
    rows = []
    for k in range(1, steps + 1):
        kinds = COMBOS[k % len(COMBOS)] if sensors == "dynamic" else tuple(sensors.split(","))
        meas = measure(uav_positions(k, emitter), kinds, emitter, noise, rng)
        t0 = time.perf_counter()
        mle.add(meas)
        est = mle.update()
        times[k - 1] = time.perf_counter() - t0
        if k in checkpoints and k not in [r[0] for r in rows]:
            t1 = time.perf_counter()
            batch = hybrid_mle(mle.measurements, guess, noise, covariance_at=mle.covariance_points)
            t_batch = time.perf_counter() - t1
            err = float(np.hypot(*(batch.position - emitter)))
            dev = float(np.hypot(*(est.position - batch.position)))
            lo = max(0, k - max(10, k // 10))
            window = times[lo:k] * 1e3
            rows.append((k, window.mean(), np.median(window), window.max(), t_batch * 1e3, err, dev / err, mle.relinearizations, est.success and batch.success))
    print(f"sensors={sensors} noise_scale={noise_scale} steps={steps}")
    print(f"{'k':>6} {'mean ms':>8} {'median':>8} {'max ms':>8} {'batch ms':>9} {'|s_b-s|':>10} {'dev/err':>10} {'relin':>6} ok")
    for k, mean, med, mx, tb, err, rel, relin, ok in rows:
        print(f"{k:>6} {mean:8.3f} {med:8.3f} {mx:8.2f} {tb:9.2f} {err:10.3e} {rel:10.2e} {relin:6d} {ok}")
    warm = times[10:] if steps > 10 else times
    print(f"all {steps} updates: mean {times.mean() * 1e3:.3f} ms; after the first 10 (compilation): "
          f"mean {warm.mean() * 1e3:.3f} ms, 99th percentile {np.percentile(warm, 99) * 1e3:.2f} ms, "
          f"max {warm.max() * 1e3:.1f} ms; re-expansions {mle.relinearizations}")
    return {"rows": rows, "times": times}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--noise-scale", type=float, default=1.0)
    parser.add_argument("--sensors", default="AOA,AOA,AOA")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.steps, args.noise_scale, args.sensors, args.seed)
