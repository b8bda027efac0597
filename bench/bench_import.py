"""Control-point import benchmark: 10⁴, 10⁵ and 10⁶ points, time and time per point.

Run: ``.venv/bin/python bench/bench_import.py`` (``--quick`` stops at 10⁵). Prints a table and
writes ``bench/results/import.json``. Measured, not asserted (issue 21): the import must be
linear in the number of points — the time per point stays flat — so that picking a 45 MB
scanner export by mistake (1.3 M points, under the 50 MB limit) costs seconds, not hours.

Each size is a comma-separated file with a header, P, N, E, Z in metres to 0.1 mm and a code,
written with :func:`core.docking.control_points.write_csv` and read back from disk with
:func:`core.docking.control_points.read_control_points` (sniffing, parsing, duplicate check,
report). The median of a few runs is reported, as wall-clock time and as the process's CPU
time (less disturbed by other work on a shared machine); 10⁶ points runs once.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import statistics
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core.docking.control_points import (  # noqa: E402
    ControlPointSet,
    read_control_points,
    write_csv,
)

SIZES = (10_000, 100_000, 1_000_000)
RUNS = {10_000: 5, 100_000: 3, 1_000_000: 1}


def points_file(folder: pathlib.Path, n: int, rng: np.random.Generator) -> pathlib.Path:
    xyz = rng.uniform([100_000, 100_000, 0], [900_000, 900_000, 50_000], (n, 3))
    points = ControlPointSet(
        tuple(f"P{k}" for k in range(n)), xyz, codes=tuple("pin" for _ in range(n))
    )
    path = folder / f"points_{n}.csv"
    write_csv(points, path)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="stop at 10⁵ points")
    args = parser.parse_args()
    sizes = SIZES[:2] if args.quick else SIZES
    rng = np.random.default_rng(21)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path = points_file(pathlib.Path(tmp), n, rng)
            times, cpu = [], []
            for _ in range(RUNS[n]):
                started, started_cpu = time.perf_counter(), time.process_time()
                points = read_control_points(path)
                times.append(time.perf_counter() - started)
                cpu.append(time.process_time() - started_cpu)
                assert len(points) == n
                assert not points.report.errors
            seconds = statistics.median(times)
            cpu_seconds = statistics.median(cpu)
            rows.append(
                {
                    "points": n,
                    "file_mb": path.stat().st_size / 1e6,
                    "seconds": seconds,
                    "us_per_point": seconds / n * 1e6,
                    "cpu_seconds": cpu_seconds,
                    "cpu_us_per_point": cpu_seconds / n * 1e6,
                    "runs": RUNS[n],
                }
            )
    print(f"{'points':>10} {'file':>9} {'time':>9} {'per point':>11} {'CPU':>9} {'per point':>11}")
    for r in rows:
        print(
            f"{r['points']:>10,} {r['file_mb']:>6.1f} MB {r['seconds']:>7.2f} s "
            f"{r['us_per_point']:>8.2f} µs {r['cpu_seconds']:>7.2f} s "
            f"{r['cpu_us_per_point']:>8.2f} µs"
        )
    out = ROOT / "bench" / "results" / "import.json"
    out.write_text(
        json.dumps(
            {"python": platform.python_version(), "machine": platform.machine(), "rows": rows},
            indent=1,
        )
        + "\n",
        encoding="utf-8",
    )


if __name__ == "__main__":
    main()
