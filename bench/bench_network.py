"""Network benchmark: 001's acceptance scenario, LM against PSO, a large network with the
sparse and the dense Jacobian, and batch intersection throughput.

Run: ``.venv/bin/python bench/bench_network.py``. Prints the tables and writes
``bench/results/network.json``. Variants are timed interleaved, repetition by repetition, so
that machine load affects them alike; compare the ratios across machines.
"""

from __future__ import annotations

import json
import pathlib
import platform
import time

import numpy as np

from core.network import (
    SwarmSettings,
    calibrate_network,
    intersect,
    network_problem,
)
from core.network.model import NetworkModel, NetworkState
from core.scenes import seed001 as sc

SIGMA = 1e-5  # rad, a-priori angle sigma of the calibrations
REPEATS = 3


def timed(fn):
    t = time.perf_counter()
    value = fn()
    return time.perf_counter() - t, value


def median_of(variants: dict, repeats: int = REPEATS):
    """Run each variant ``repeats`` times, interleaved; return {name: (median s, last result)}."""
    times = {k: [] for k in variants}
    last = {}
    for _ in range(repeats):
        for name, fn in variants.items():
            seconds, last[name] = timed(fn)
            times[name].append(seconds)
    return {k: (float(np.median(v)), last[k]) for k, v in times.items()}


def objective(cal) -> float:
    """001 eq 33's max |e| (mm) at a calibration's solution: plane and distance residuals."""
    values = [np.nanmax(np.abs(cal.residuals_mm))]
    if cal.distance_residuals.size:
        values.append(np.max(np.abs(cal.distance_residuals)))
    return float(max(values))


# ---------------------------------------------------------------------------- 001 scenario
def scenario_001():
    rows, out = [], {}
    cases = [
        ("distance", "none"),
        ("distance", "all"),
        ("coordinates", "none"),
        ("coordinates", "all"),
    ]
    for scheme, internal in cases:
        for algorithm in ("lm", "pso"):
            runs = [
                sc.calibration_experiment(scheme, algorithm, internal=internal)
                for _ in range(REPEATS)
            ]
            e = runs[-1]
            seconds = float(np.median([r.seconds for r in runs]))
            stats = sc.paper_statistics(e.errors)
            true_stats = sc.paper_statistics(e.errors_true_stations)
            cal = e.calibration
            row = {
                "scheme": scheme,
                "internal": internal,
                "algorithm": algorithm,
                "iterations": cal.iterations,
                "evaluations": cal.evaluations,
                "seconds": seconds,
                "objective_max_abs_e_mm": objective(cal),
                "test_total_me_mm": stats["total_me"],
                "test_total_std_mm": stats["total_std"],
                "test_total_me_true_stations_mm": true_stats["total_me"],
                "usable": cal.determinacy.usable,
                "stations": [
                    {
                        "position_m": (s.translation / 1000).tolist(),
                        "attitude_deg": np.degrees(a).tolist(),
                        "phi1_deg": float(np.degrees(cal.internals[k, 0])),
                        "phi2_deg": float(np.degrees(cal.internals[k, 1])),
                        "theta_off_deg": float(np.degrees(cal.internals[k, 2])),
                        "delta_z_mm": float(cal.internals[k, 3]),
                    }
                    for k, (s, a) in enumerate(zip(cal.stations, cal.attitudes, strict=True))
                ],
            }
            rows.append(row)
    out["calibrations"] = rows

    # PSO and LM from the same start, a few millimetres off (001 Table VI's question).
    stations, frame = sc.table_i_stations(), sc.table_i_frame()
    angles = sc.TABLE_I_ERROR.apply(sc.observe(stations, frame), np.random.default_rng(0))
    problem = network_problem(
        [s.transmitter for s in stations],
        angles,
        sigma=SIGMA,
        distances=sc.frame_distance_pairs(),
        internal="none",
    )
    exact = calibrate_network(problem)
    rng = np.random.default_rng(4)
    start = NetworkState(
        np.stack([s.rotation for s in exact.stations]),
        np.stack([s.translation for s in exact.stations]) + np.array([[0, 0, 0], [2.0, 0.0, -1.5]]),
        exact.internals,
        exact.receivers + rng.uniform(-1.5, 1.5, exact.receivers.shape),
    )
    paper = NetworkModel(problem, start, "paper")
    start_objective = float(np.max(np.abs(paper.residuals(np.zeros(paper.layout.size)))))
    variants = {
        "lm_angle": lambda: calibrate_network(problem, initial=start),
        "lm_paper": lambda: calibrate_network(problem, initial=start, form="paper"),
        "pso_64": lambda: calibrate_network(problem, algorithm="pso", initial=start, rng=3),
        "pso_256": lambda: calibrate_network(
            problem, algorithm="pso", initial=start, rng=3, swarm=SwarmSettings(particles=256)
        ),
    }
    timing = median_of(variants)
    same_start = {}
    for name, (seconds, cal) in timing.items():
        same_start[name] = {
            "seconds": seconds,
            "iterations": cal.iterations,
            "evaluations": cal.evaluations,
            "objective_max_abs_e_mm": objective(cal),
            "receiver_max_error_mm": float(np.max(np.abs(cal.receivers - exact.receivers))),
        }
    out["same_start"] = {"start_objective_mm": start_objective, "variants": same_start}
    return out


def print_001(out):
    print("001 scenario (Table I scene, 15″ constant scan-angle error, 0×randn)")
    print(
        f"{'scheme':12s} {'internal':8s} {'alg':4s} {'iter':>5s} {'evals':>7s} {'time s':>8s} "
        f"{'max|e| mm':>10s} {'test ME mm':>10s} {'usable':>6s}"
    )
    for r in out["calibrations"]:
        print(
            f"{r['scheme']:12s} {r['internal']:8s} {r['algorithm']:4s} {r['iterations']:5d} "
            f"{r['evaluations']:7d} {r['seconds']:8.3f} {r['objective_max_abs_e_mm']:10.2e} "
            f"{r['test_total_me_mm']:10.3f} {r['usable']!s:>6s}"
        )
    print()
    print("Table II style: calibrated parameters, L-M, all internal parameters free (001's choice)")
    print(f"{'':24s} {'theoretical':>24s} {'distance scheme':>26s} {'coordinate scheme':>26s}")
    chosen = {
        r["scheme"]: r
        for r in out["calibrations"]
        if r["internal"] == "all" and r["algorithm"] == "lm"
    }
    truth = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ((10.0, 0.0, 0.0), (0.0, 0.0, 0.0))]
    for k in range(2):
        d, c = chosen["distance"]["stations"][k], chosen["coordinates"]["stations"][k]

        def triple(v, digits):
            return "(" + ", ".join(f"{x:.{digits}f}" for x in v) + ")"

        print(
            f"T{k + 1} coordinate (m)       {triple(truth[k][0], 5):>24s} "
            f"{triple(d['position_m'], 5):>26s} {triple(c['position_m'], 5):>26s}"
        )
        print(
            f"T{k + 1} attitude (°)         {triple(truth[k][1], 5):>24s} "
            f"{triple(d['attitude_deg'], 5):>26s} {triple(c['attitude_deg'], 5):>26s}"
        )
        for key, label, nominal in (
            ("phi1_deg", "φ1 (°)", 45.0),
            ("phi2_deg", "φ2 (°)", -45.0),
            ("theta_off_deg", "θoff (°)", -90.0),
            ("delta_z_mm", "Δz (mm)", 0.1),
        ):
            print(f"T{k + 1} {label:20s} {nominal:24.5f} {d[key]:26.5f} {c[key]:26.5f}")
    print()
    iterations, me = sc.PAPER_TABLE_VI_ITERATIONS, sc.PAPER_TABLE_V_TOTAL_ME
    print(f"paper Table VI: L-M {iterations['lm']} iterations, PSO {iterations['pso']}")
    print(f"paper Table V total ME (mm): L-M {me['lm']}, PSO {me['pso']}")
    r0 = out["calibrations"][0]
    print(
        "test receivers positioned with the TRUE stations: total ME "
        f"{r0['test_total_me_true_stations_mm']:.3f} mm (paper Table III 'theoretical value': "
        f"{sc.PAPER_TABLE_III_TOTAL_ME['theoretical']})"
    )
    print()
    s = out["same_start"]
    print(
        "LM and PSO from the same start (receivers ±1.5 mm, T2 2.5 mm off; max|e| "
        f"{s['start_objective_mm']:.3f} mm)"
    )
    header = ("variant", "time s", "iter", "evals", "max|e| mm", "receiver err mm")
    print("{:10s} {:>8s} {:>6s} {:>8s} {:>10s} {:>16s}".format(*header))
    for name, v in s["variants"].items():
        print(
            f"{name:10s} {v['seconds']:8.3f} {v['iterations']:6d} {v['evaluations']:8d} "
            f"{v['objective_max_abs_e_mm']:10.2e} {v['receiver_max_error_mm']:16.4f}"
        )
    v = s["variants"]
    print(f"time PSO(64) / LM(angle): {v['pso_64']['seconds'] / v['lm_angle']['seconds']:.0f}×")
    print()


# ---------------------------------------------------------------------------- large network
def large_network():
    out = {}
    for transmitters, bars in ((4, 25), (6, 100), (8, 200)):
        hall = sc.hall_network(np.random.default_rng(3), transmitters=transmitters, bars=bars)
        angles = hall.angles(np.random.default_rng(4), SIGMA)
        problem = network_problem(
            [s.transmitter for s in hall.stations],
            angles,
            sigma=SIGMA,
            distances=hall.distances,
            internal="all",
        )
        variants = {
            "sparse": lambda p=problem: calibrate_network(p, jacobian="sparse"),
            "dense": lambda p=problem: calibrate_network(p, jacobian="dense"),
        }
        timing = median_of(variants, repeats=REPEATS if transmitters < 8 else 1)
        sparse, dense = timing["sparse"][1], timing["dense"][1]
        key = f"{transmitters}tx_{2 * bars}rx"
        out[key] = {
            "transmitters": transmitters,
            "receivers": 2 * bars,
            "distances": bars,
            "unknowns": len(sparse.parameter_names),
            "equations": sparse.determinacy.equations,
            "sparse_seconds": timing["sparse"][0],
            "dense_seconds": timing["dense"][0],
            "sparse_iterations": sparse.iterations,
            "dense_iterations": dense.iterations,
            "max_receiver_difference_mm": float(np.max(np.abs(sparse.receivers - dense.receivers))),
            "receiver_rms_error_mm": float(np.sqrt(np.mean((sparse.receivers - hall.points) ** 2))),
            "variance_factor": sparse.variance_factor,
        }
    return out


def print_large(out):
    print("Large network (scale bars in a hall, all internal parameters estimated), end to end")
    print(
        f"{'network':12s} {'unknowns':>8s} {'equations':>9s} {'sparse s':>9s} {'iter':>5s} "
        f"{'dense s':>9s} {'iter':>5s} {'dense/sparse':>12s} {'Δ mm':>8s}"
    )
    for key, r in out.items():
        print(
            f"{key:12s} {r['unknowns']:8d} {r['equations']:9d} {r['sparse_seconds']:9.2f} "
            f"{r['sparse_iterations']:5d} {r['dense_seconds']:9.2f} {r['dense_iterations']:5d} "
            f"{r['dense_seconds'] / r['sparse_seconds']:11.1f}× "
            f"{r['max_receiver_difference_mm']:8.1e}"
        )
    print()


# ---------------------------------------------------------------------------- batch intersection
def batch_throughput():
    out = {}
    hall = sc.hall_network(np.random.default_rng(5), transmitters=4, bars=10)
    receivers, epochs = 20, 2500
    for count in (2, 4):
        stations = hall.stations[:count]
        true = sc.observe(stations, hall.points)
        rng = np.random.default_rng(6)
        stream = true[:, None] + rng.normal(scale=SIGMA, size=(count, epochs, receivers, 2))
        variants = {
            "linear (eq 15)": lambda s=stations, a=stream: intersect(
                s, a, method="linear", sigma=SIGMA
            ),
            "ML": lambda s=stations, a=stream: intersect(s, a, sigma=SIGMA),
            "ML + IGG": lambda s=stations, a=stream: intersect(s, a, "igg", sigma=SIGMA),
        }
        timing = median_of(variants)
        points = receivers * epochs
        out[f"{count} stations"] = {name: points / t for name, (t, _) in timing.items()}
        out[f"{count} stations"]["points"] = points
    return out


def print_batch(out):
    print("Batch intersection throughput (20 receivers × 2500 epochs per call), points per second")
    names = [k for k in next(iter(out.values())) if k != "points"]
    print(f"{'stations':10s} " + " ".join(f"{n:>16s}" for n in names))
    for key, r in out.items():
        print(f"{key:10s} " + " ".join(f"{r[n]:16,.0f}" for n in names))
    need = 50 * 4 * 20
    print(f"a live 50 Hz stream of 4 transmitters × 20 receivers needs {need:,} points per second")
    print()


# ---------------------------------------------------------------------------- acceptance tables
def acceptance():
    cal = sc.calibration_experiment("distance", "lm").calibration
    true = sc.table_i_stations()
    out = {"repeated_point": {}, "whole_space": {}}
    for label, stations in (("calibrated", cal.stations), ("true", true)):
        for interference in ("literal", "interference"):
            e = sc.repeated_point_experiment(
                stations, interference=None if interference == "literal" else sc.Interference()
            )
            out["repeated_point"][f"{label}, {interference}"] = {
                "epochs_hit": int(e.hit.sum()),
                "epochs_flagged": int(e.unresolved.sum()),
                **{name: e.me_std(name) for name in e.distances},
                "ML + IGG, flagged epochs dropped": e.me_std("ML + IGG", accepted_only=True),
            }
        w = sc.whole_space_experiment(stations)
        out["whole_space"][label] = {
            "points": len(w.points),
            "excluded": w.excluded,
            **{name: (w.mean_error(name), w.mean_error(name, 10000.0)) for name in w.errors},
        }
    return out


def print_acceptance(out):
    print(
        "001 §V.A.3: receiver (4600, 10000, 700) measured 100 times, 15″ + 5″×rand "
        "(ME, STD of Δd in mm)"
    )
    print(f"paper Table VII: MLE {sc.PAPER_TABLE_VII['mle']}, LSE {sc.PAPER_TABLE_VII['lse']}")
    for key, r in out["repeated_point"].items():
        print(
            f"  stations {key}: {r['epochs_hit']} epochs with gross errors, "
            f"{r['epochs_flagged']} flagged"
        )
        for name, value in r.items():
            if isinstance(value, tuple | list):
                print(f"    {name:34s} ME {value[0]:6.3f}  STD {value[1]:6.3f}")
    print()
    print("001 Table VIII: mean Δd (mm) over the 10 m cube and on the plane Y = 10 m")
    paper = sc.PAPER_TABLE_VIII
    print(f"paper: MLE {paper['mle']}, LSE {paper['lse']}  (total, Y = 10 m)")
    for key, r in out["whole_space"].items():
        print(f"  stations {key}: {r['points']} grid points ({r['excluded']} left out)")
        for name, value in r.items():
            if isinstance(value, tuple | list):
                print(f"    {name:20s} total {value[0]:6.3f}   Y = 10 m {value[1]:6.3f}")
    print()


def main() -> None:
    machine = platform.processor() or platform.machine()
    print(f"Network benchmark — {machine}, Python {platform.python_version()}")
    print()
    results = {"scenario_001": scenario_001()}
    print_001(results["scenario_001"])
    results["large_network"] = large_network()
    print_large(results["large_network"])
    results["batch_points_per_second"] = batch_throughput()
    print_batch(results["batch_points_per_second"])
    results["acceptance"] = acceptance()
    print_acceptance(results["acceptance"])
    path = pathlib.Path(__file__).parent / "results" / "network.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
