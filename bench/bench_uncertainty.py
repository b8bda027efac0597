"""Uncertainty benchmark: 003's Monte Carlo (10 000 trials × 156 directions), vectorized
against the per-trial Python loop, GUM, and 100 × 100 maps (two-transmitter network and
single-station resection).

Run: ``.venv/bin/python bench/bench_uncertainty.py``. Prints the table and writes
``bench/results/uncertainty.json``. Targets (issue 6): Monte Carlo under 1 s, network map
under 1 s. Vectorized variants are timed as the median of interleaved repetitions; the loop
runs once (it takes tens of seconds).
"""

from __future__ import annotations

import json
import pathlib
import platform
import time

import numpy as np

from core.scenes import seed001 as sc
from core.scenes.seed000 import seed000_array, seed000_transmitter
from core.uncertainty.angles import (
    AngleModelInputs,
    gum_angles,
    monte_carlo_angles,
    monte_carlo_angles_loop,
)
from core.uncertainty.coverage import _quantile_table
from core.uncertainty.maps import MapGrid, network_map, resection_map
from core.uncertainty.points import AngleNoise
from core.uncertainty.sensitivity import PAPER_AZIMUTHS, PAPER_ELEVATIONS

REPEATS = 5
TRIALS = 10_000


def timed(fn):
    t = time.perf_counter()
    value = fn()
    return time.perf_counter() - t, value


def median_of(variants: dict, repeats: int = REPEATS) -> dict:
    times = {k: [] for k in variants}
    for _ in range(repeats):
        for name, fn in variants.items():
            times[name].append(timed(fn)[0])
    return {k: float(np.median(v)) for k, v in times.items()}


def main() -> None:
    inputs = AngleModelInputs()
    A, E = np.meshgrid(PAPER_AZIMUTHS, PAPER_ELEVATIONS)
    stations = sc.table_i_stations()
    network_grid = MapGrid.vertical(
        10000.0, np.linspace(0, 10000, 100), np.linspace(-5000, 5000, 100)
    )
    tx, array = seed000_transmitter(), seed000_array(position_sigma=0.1)
    resection_grid = MapGrid.horizontal(
        -1126.5, np.linspace(3000, 16000, 100), np.linspace(-6000, 6000, 100), frame="tx"
    )
    noise = AngleNoise.of_reading(5 / np.sqrt(12) * sc.ARCSEC)

    first_map, _ = timed(lambda: network_map(stations, network_grid, noise=noise))
    _quantile_table.cache_clear()
    table_build, _ = timed(lambda: _quantile_table(0.95))

    variants = {
        "Monte Carlo, vectorized (10 000 trials × 156 directions)": lambda: monte_carlo_angles(
            inputs, A, E, trials=TRIALS, rng=1
        ),
        "Monte Carlo, vectorized, 100 revolutions averaged": lambda: monte_carlo_angles(
            inputs.replace(revolutions=100), A, E, trials=TRIALS, rng=1
        ),
        "GUM, analytic Jacobian (156 directions)": lambda: gum_angles(inputs, A, E),
        "network map 100 × 100, two transmitters (001 scene)": lambda: network_map(
            stations, network_grid, noise=noise
        ),
        "network map 100 × 100 with station calibration covariance": lambda: network_map(
            stations,
            network_grid,
            noise=noise,
            station_covariances=np.stack([np.diag([1e-10] * 3 + [0.01] * 3)] * 2),
        ),
        "resection map 100 × 100, 6-receiver array with calibration σ": lambda: resection_map(
            tx, array, resection_grid
        ),
    }
    medians = median_of(variants)
    loop_seconds, _ = timed(lambda: monte_carlo_angles_loop(inputs, A, E, trials=TRIALS, rng=1))

    vec = medians["Monte Carlo, vectorized (10 000 trials × 156 directions)"]
    rows = [(k, v) for k, v in medians.items()]
    rows.insert(1, ("Monte Carlo, per-trial Python loop (same model), one run", loop_seconds))
    width = max(len(k) for k, _ in rows)
    print(f"{'variant':<{width}}  {'seconds':>9}")
    for name, seconds in rows:
        print(f"{name:<{width}}  {seconds:>9.3f}")
    print(f"{'first network map of a process (incl. the 95 % table)':<{width}}  {first_map:>9.3f}")
    print(f"{'  of which building the 95 % radius table':<{width}}  {table_build:>9.3f}")
    print(f"\nloop / vectorized Monte Carlo: {loop_seconds / vec:.0f}×")
    print(
        "targets: Monte Carlo < 1 s: "
        + ("met" if vec < 1 else "MISSED")
        + "; network map < 1 s: "
        + (
            "met"
            if medians["network map 100 × 100, two transmitters (001 scene)"] < 1
            else "MISSED"
        )
    )

    out = {
        "seconds_median": medians,
        "loop_seconds": loop_seconds,
        "loop_over_vectorized": loop_seconds / vec,
        "first_network_map_seconds": first_map,
        "radius_table_seconds": table_build,
        "trials": TRIALS,
        "directions": int(A.size),
        "machine": {"python": platform.python_version(), "numpy": np.__version__},
    }
    path = pathlib.Path(__file__).parent / "results" / "uncertainty.json"
    path.write_text(json.dumps(out, indent=2, ensure_ascii=False) + "\n")


if __name__ == "__main__":
    main()
