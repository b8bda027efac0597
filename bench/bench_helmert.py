"""Helmert benchmark: estimation time with full covariance for 3–10,000 points, variants side
by side, and agreement with pyproj.

Run: ``.venv/bin/python bench/bench_helmert.py``. Prints a table and writes
``bench/results/helmert.json``. Variants are timed interleaved, call by call, on the same
data, so that machine load affects them alike; compare the ratios across machines.

Variants (each returns the parameters, the 7×7 covariance, the w-tests and MDBs):
  closed form   — ``fit_similarity`` only (Umeyama; no covariance), the floor
  7-param       — ``estimate(..., leave_one_out=False)``, σ on the target side
  rigid         — the same with ``scale=False``
  both sides    — full (3, 3) covariances on both sides (weights re-evaluated)
  robust        — IGG reweighting, 5 % of the points with 50 mm gross errors
  + LOO         — the default with the leave-one-out view (only up to 100 points)
pyproj: the Table 5 transform exported with ``to_proj`` in both conventions, 10,000
points through pyproj and through ``Helmert.apply``; the largest difference in mm.
"""

from __future__ import annotations

import json
import pathlib
import platform
import time

import numpy as np

from core.docking.estimate import CONVENTIONS, Helmert, estimate
from core.geometry.rotations import fit_similarity

SIZES = (3, 10, 100, 10_000)
TABLE5 = Helmert.from_parameters(
    [113526.6, 97152.5, 8704.9],
    [-0.0240148, -0.028201, 0.889006],
    (0.99880 - 1.0) * 1e6,
    convention="position_vector",
)


def calls_for(n: int) -> int:
    return {3: 300, 10: 300, 100: 100, 10_000: 9}[n]


def timed(fn) -> float:
    t = time.perf_counter_ns()
    fn()
    return (time.perf_counter_ns() - t) / 1e6  # ms


def scene(rng, n):
    x = rng.uniform(-12000, 12000, (n, 3))
    x[:, 2] = rng.uniform(-1500, 2500, n)
    cov_s = np.empty((n, 3, 3))
    u = x / np.linalg.norm(x, axis=1, keepdims=True)
    cov_s[:] = 0.2**2 * np.eye(3)
    cov_s += (1.5**2 - 0.2**2) * u[:, :, None] * u[:, None, :]
    y = TABLE5.apply(x) + rng.normal(size=x.shape)
    gross = y.copy()
    hit = rng.random(n) < 0.05
    hit[: max(1, n // 20) if n >= 10 else 0] = n >= 10
    gross[hit] += rng.choice([-50.0, 50.0], size=(int(hit.sum()), 3))
    return x, y, cov_s, gross


def main() -> None:
    rng = np.random.default_rng(1)
    variants = ("closed form", "7-param", "rigid", "both sides", "robust", "+ LOO")
    rows = []
    for n in SIZES:
        samples = {v: [] for v in variants}
        for _ in range(calls_for(n)):
            x, y, cov_s, gross = scene(rng, n)
            samples["closed form"].append(timed(lambda x=x, y=y: fit_similarity(x, y)))
            samples["7-param"].append(
                timed(lambda x=x, y=y: estimate(x, y, target_covariance=1.0, leave_one_out=False))
            )
            samples["rigid"].append(
                timed(
                    lambda x=x, y=y: estimate(
                        x, y, scale=False, target_covariance=1.0, leave_one_out=False
                    )
                )
            )
            samples["both sides"].append(
                timed(
                    lambda x=x, y=y, c=cov_s: estimate(
                        x, y, source_covariance=c, target_covariance=1.0, leave_one_out=False
                    )
                )
            )
            if n >= 10:
                samples["robust"].append(
                    timed(
                        lambda x=x, g=gross: estimate(
                            x, g, target_covariance=1.0, robust=True, leave_one_out=False
                        )
                    )
                )
            if n <= 100:
                samples["+ LOO"].append(
                    timed(lambda x=x, y=y: estimate(x, y, target_covariance=1.0))
                )
        medians = {v: (float(np.median(s)) if s else None) for v, s in samples.items()}
        rows.append({"points": n, "median_ms": medians})

    # Agreement with pyproj: 10,000 points 100 m around the site origin.
    from pyproj import Transformer

    points = rng.uniform(-2e5, 2e5, (10_000, 3)) + TABLE5.translation
    agreement = {}
    for convention in CONVENTIONS:
        text = TABLE5.to_proj(convention)
        t = Transformer.from_pipeline(text)
        px, py, pz = t.transform(*(points.T / 1e3))
        ours = TABLE5.apply(points)
        agreement[convention] = float(np.abs(np.column_stack([px, py, pz]) * 1e3 - ours).max())
        back = np.column_stack(t.transform(px, py, pz, direction="INVERSE")) * 1e3
        agreement[convention + " inverse"] = float(
            np.abs(back - TABLE5.inverse().apply(ours)).max()
        )

    header = f"{'points':>7} | " + " | ".join(f"{v:>11}" for v in variants)
    print("Helmert estimation with covariance, median time per call (ms)")
    print(header)
    print("-" * len(header))
    for row in rows:
        cells = [
            f"{row['median_ms'][v]:11.3f}" if row["median_ms"][v] is not None else f"{'—':>11}"
            for v in variants
        ]
        print(f"{row['points']:>7} | " + " | ".join(cells))
    print()
    print("Ratio to the 7-parameter estimate (same data, interleaved):")
    for row in rows:
        base = row["median_ms"]["7-param"]
        ratios = ", ".join(
            f"{v} {row['median_ms'][v] / base:.2f}×"
            for v in variants
            if v != "7-param" and row["median_ms"][v] is not None
        )
        print(f"  {row['points']:>6} points: {ratios}")
    print()
    print("pyproj agreement (Table 5 transform via to_proj, 10,000 points), max |Δ| in mm:")
    for key, value in agreement.items():
        print(f"  {key:<26} {value:.2e}")

    out = pathlib.Path(__file__).parent / "results" / "helmert.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "machine": platform.platform(),
                "python": platform.python_version(),
                "timings": rows,
                "pyproj_max_difference_mm": agreement,
            },
            indent=2,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()
