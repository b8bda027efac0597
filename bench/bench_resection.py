"""Resection benchmark: latency, accuracy against the Cramér–Rao bound, batch throughput,
and wrong results and refusals in hard classes against the code at main.

Run: ``.venv/bin/python -m bench.bench_resection`` from the repository root (``--coplanar``:
only the coplanar plate against the seed-000 array, main's code and today's; ``--hard``: that
and the hard classes; ``--against REV``: another revision's code in main's place). Prints
tables and writes ``bench/results/resection.json``. The variants are timed interleaved, call
by call, so that machine load affects them alike; the ratios are what to compare across
machines. main's ``core/station/resection.py`` is read with ``git show`` and imported beside
the current one.

Hard classes (:mod:`bench.resection_cases`): the array 30 m away; near fan 1's elevation
limit with some receivers seeing fan 2 only; one angle off by 2 mrad. A result is *wrong*
when its probe is more than 10 of its a-priori standard deviations from the truth; *silent*
when it is wrong and its global test passes (a main from before issue 17 has no global
test: every wrong result of it is silent); *flagged* when it is wrong or failing and says
so; *refused* when resect raised a FieldCal error.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import importlib.util
import json
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench.resection_cases import CLASSES, scene
from core.errors import FieldCalError
from core.instruments.array import ReceiverArray
from core.scenes.seed000 import (
    seed000_array,
    seed000_postures,
    seed000_transmitter,
    simulate_angles,
)
from core.station import resection as rs

SIGMA = 1e-5
CALLS = 1000
TRIALS = 1000
BATCH = 10_000

# The refinement's drivers: resect's (MINPACK's lmder through leastsq), the same lmder
# through least_squares, and least_squares differencing the residuals (the baseline).
SOLVERS = (("minpack", ""), ("least_squares", "_least_squares"), ("least_squares-fd", "_fd"))


def crb_probe_rms(tx, array, pose):
    angles = tx.predict_angles(pose.apply(array.positions))
    inv_sigma = np.full(angles.shape, 1 / SIGMA)
    _, J, _ = rs.linearize_poses(
        tx, array.positions, angles, inv_sigma, pose.rotation, pose.translation
    )
    J = J.reshape(-1, 6)
    return float(np.sqrt(np.trace(np.linalg.inv(J.T @ J)[3:, 3:])))


def timed(fn):
    t = time.perf_counter_ns()
    fn()
    return (time.perf_counter_ns() - t) / 1e3  # µs


@contextlib.contextmanager
def refinement_through(solver):
    """resect with its refinement through another driver of the same MINPACK lmder."""
    original = rs._refine_so3
    rs._refine_so3 = functools.partial(original, solver=solver)
    try:
        yield
    finally:
        rs._refine_so3 = original


def cpu_steal_share(before, after):
    """Share of the machine's time the hypervisor gave to others, from /proc/stat (Linux)."""
    if before is None or after is None:
        return None
    spent = [b - a for a, b in zip(before, after, strict=True)]
    return spent[7] / sum(spent) if sum(spent) else None


def read_cpu_times():
    try:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError, IndexError):
        return None


HARD_TRIALS = 2000


def baseline_revision() -> str:
    """The revision "main" stands for in the tables: ``--against REV``, by default main."""
    if "--against" in sys.argv:
        return sys.argv[sys.argv.index("--against") + 1]
    return "main"


def resection_at_main():
    """core/station/resection.py as it is at main (or ``--against REV``), imported under
    another name."""
    root = pathlib.Path(__file__).resolve().parents[1]
    text = subprocess.run(
        ["git", "show", f"{baseline_revision()}:core/station/resection.py"],
        check=True,
        capture_output=True,
        text=True,
        cwd=root,
    ).stdout
    path = pathlib.Path(tempfile.mkdtemp()) / "resection_at_main.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("resection_at_main", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def hard_classes(old) -> dict:
    """Counts of wrong / refused results per hard class, main's code against today's, with
    and without gross-error rejection; and the latency of both on the seed-000 scene."""
    tx, array = seed000_transmitter(), seed000_array()
    table = {}
    for kind in CLASSES:
        for reject in (False, True):
            rng = np.random.default_rng(7)
            counts = {
                "main": {"silent": 0, "flagged": 0, "refused": 0},
                "now": {"silent": 0, "flagged": 0, "refused": 0},
            }
            for _ in range(HARD_TRIALS):
                pose, angles = scene(kind, rng)
                for name, module in (("main", old), ("now", rs)):
                    try:
                        r = module.resect(
                            tx, array, angles, sigma=SIGMA, reject_gross_errors=reject
                        )
                    except FieldCalError:
                        counts[name]["refused"] += 1
                        continue
                    sigma = np.sqrt(np.trace(r.covariance_apriori[3:, 3:]))
                    wrong = np.linalg.norm(r.probe - pose.translation) > 10 * sigma
                    if not hasattr(r, "global_test_passed"):  # main before issue 17
                        counts[name]["silent"] += int(wrong)
                    elif wrong and r.global_test_passed:
                        counts[name]["silent"] += 1
                    elif wrong or not r.global_test_passed:
                        counts[name]["flagged"] += 1
            table[f"{kind}{', rejecting' if reject else ''}"] = counts
    pose = seed000_postures()[0]
    rng = np.random.default_rng(2)
    latency = {"main": [], "now": []}
    for _ in range(CALLS):
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        for name, module in (("main", old), ("now", rs)):
            latency[name].append(
                timed(lambda m=module, a=angles: m.resect(tx, array, a, sigma=SIGMA))
            )
    return {"classes": table, "latency_us": {k: float(np.median(v)) for k, v in latency.items()}}


def print_hard(result: dict) -> None:
    print(f"Hard classes, {HARD_TRIALS} scenes each (σ = {SIGMA:g} rad), main → now")
    print(f"{'class':26s} {'main silent':>11s} {'main flagged':>13s} {'main refused':>13s} "
          f"{'now silent':>11s} {'now flagged':>12s} {'now refused':>12s}")  # fmt: skip
    for kind, c in result["classes"].items():
        print(
            f"{kind:26s} {c['main']['silent']:11d} {c['main']['flagged']:13d} "
            f"{c['main']['refused']:13d} {c['now']['silent']:11d} {c['now']['flagged']:12d} "
            f"{c['now']['refused']:12d}"
        )
    lat = result["latency_us"]
    print(
        f"resect median on the seed-000 scene: main {lat['main']:.0f} µs, now {lat['now']:.0f} µs "
        f"({lat['now'] / lat['main']:.2f}×)"
    )


COPLANAR_CALLS = 1000


def hexagon_plate(radius: float = 300.0) -> ReceiverArray:
    """Six receivers on a flat plate (a hexagon of ``radius`` mm): the common coplanar build."""
    angle = np.linspace(0.0, 2 * np.pi, 7)[:-1]
    return ReceiverArray(
        np.c_[radius * np.cos(angle), radius * np.sin(angle), np.zeros(6)],
        names=tuple(f"H{k}" for k in range(6)),
    )


def coplanar_vs_seed000(old) -> dict:
    """Median resect latency of a coplanar hexagonal plate (planar linear start) and of the
    seed-000 array (linear start) at the same four 000 postures, main's code and today's, all four
    timed interleaved call by call."""
    tx, seed, plate = seed000_transmitter(), seed000_array(), hexagon_plate()
    poses = seed000_postures()
    rng = np.random.default_rng(3)
    samples = collections.defaultdict(list)
    for i in range(COPLANAR_CALLS):
        pose = poses[i % len(poses)]
        scenes = {
            "seed000": (seed, simulate_angles(tx, seed, pose, rng, sigma=SIGMA)),
            "coplanar": (plate, simulate_angles(tx, plate, pose, rng, sigma=SIGMA)),
        }
        for name, module in (("main", old), ("now", rs)):
            for scene_name, (array, angles) in scenes.items():
                samples[name, scene_name].append(
                    timed(lambda m=module, r=array, a=angles: m.resect(tx, r, a, sigma=SIGMA))
                )
    medians = {f"{n}/{s}": float(np.median(v)) for (n, s), v in samples.items()}
    return {
        "baseline": baseline_revision(),
        "median_us": medians,
        "ratio": {n: medians[f"{n}/coplanar"] / medians[f"{n}/seed000"] for n in ("main", "now")},
    }


def print_coplanar(result: dict) -> None:
    med, ratio = result["median_us"], result["ratio"]
    print(
        "Coplanar hexagonal plate (6 receivers, r = 300 mm, planar linear start, P3P behind "
        f"it) against the seed-000 array (linear start), the four 000 postures, "
        f"σ = {SIGMA:g} rad, {COPLANAR_CALLS} calls each, interleaved"
    )
    print(f"{'code':8s} {'seed-000 µs':>12s} {'coplanar µs':>12s} {'coplanar / seed-000':>20s}")
    for name in ("main", "now"):
        label = baseline_revision()[:8] if name == "main" else name
        print(
            f"{label:8s} {med[name + '/seed000']:12.0f} {med[name + '/coplanar']:12.0f} "
            f"{ratio[name]:19.2f}×"
        )
    print(
        f"coplanar resection, {baseline_revision()[:8]} / now: "
        f"{med['main/coplanar'] / med['now/coplanar']:.1f}× "
        "faster (target: coplanar ≤ 1.5 × seed-000)"
    )


def main() -> None:
    old = resection_at_main()
    coplanar = coplanar_vs_seed000(old)
    print_coplanar(coplanar)
    print()
    if "--coplanar" in sys.argv:
        path = pathlib.Path(__file__).parent / "results" / "resection_coplanar.json"
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(coplanar, indent=2))
        return
    hard = hard_classes(old)
    print_hard(hard)
    print()
    if "--hard" in sys.argv:
        path = pathlib.Path(__file__).parent / "results" / "resection_hard.json"
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(hard, indent=2))
        return
    tx, array, poses = seed000_transmitter(), seed000_array(), seed000_postures()
    rng = np.random.default_rng(1)
    pose = poses[0]
    sig = np.full((len(array), 2), SIGMA)
    x = array.positions

    def start(angles, obs):
        """The start resect uses: 000's linear estimate, then fitted to the measured planes."""
        planes = rs._MeasuredPlanes(tx, x, angles, obs)
        R0, T0 = rs._linear_initial(planes)
        return planes, R0, T0

    def fitted(planes, R0, T0):
        return rs._fit_planes_on_so3(planes, sig.ravel()[planes.rows], R0, T0)

    def refine(angles, planes, R, T, solver="minpack"):
        return timed(lambda: rs._refine_so3(tx, planes, angles, sig, R, T, solver=solver))

    def resect_through(angles, solver):
        with refinement_through(solver):
            return timed(lambda: rs.resect(tx, array, angles, sigma=SIGMA))

    samples = collections.defaultdict(list)
    cpu_before = read_cpu_times()
    for _ in range(CALLS):
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        obs = np.isfinite(angles)
        samples["so3"].append(timed(lambda a=angles: rs.resect(tx, array, a, sigma=SIGMA)))
        samples["so3_least_squares"].append(resect_through(angles, "least_squares"))
        samples["paper"].append(
            timed(lambda a=angles: rs.resect(tx, array, a, sigma=SIGMA, method="paper"))
        )
        init_us = timed(lambda a=angles, o=obs: start(a, o))
        planes, R_lin, T_lin = start(angles, obs)
        fit_us = timed(lambda p=planes, R=R_lin, T=T_lin: fitted(p, R, T))
        R0, T0 = fitted(planes, R_lin, T_lin)
        samples["init"].append(init_us)
        samples["fit"].append(fit_us)
        for solver, suffix in SOLVERS:
            refine_us = refine(angles, planes, R0, T0, solver)
            samples["refine" + suffix].append(refine_us)
            samples["fit_and_refine" + suffix].append(fit_us + refine_us)
            # From 000's linear estimate alone, which takes LM several steps.
            samples["refine_linear" + suffix].append(refine(angles, planes, R_lin, T_lin, solver))
        samples["total_linear_fd"].append(init_us + samples["refine_linear_fd"][-1])
    steal = cpu_steal_share(cpu_before, read_cpu_times())

    def stats(name):
        v = np.array(samples[name])
        return float(np.median(v)), float(np.percentile(v, 95))

    # Accuracy against the Cramér–Rao bound, both formulations on the same data.
    bound = crb_probe_rms(tx, array, pose)
    err = {"so3": [], "paper": []}
    for _ in range(TRIALS):
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        for method in err:
            r = rs.resect(tx, array, angles, sigma=SIGMA, method=method)
            err[method].append(np.sum((r.probe - pose.translation) ** 2))
    rms = {m: float(np.sqrt(np.mean(v))) for m, v in err.items()}

    # Batch mode: every revolution of a capture at once.
    epochs = simulate_angles(tx, array, pose, rng, sigma=SIGMA, epochs=BATCH)
    t = time.perf_counter()
    batch = rs.resect_batch(tx, array, epochs, sigma=SIGMA)
    batch_s = time.perf_counter() - t
    assert batch.converged.all()

    rows = [
        ("resect, SO(3) angle-domain (incl. initial estimate, statistics)", *stats("so3")),
        (
            "resect, the same with its lmder called through least_squares",
            *stats("so3_least_squares"),
        ),
        ("resect, 000 penalty formulation (incl. initial estimate)", *stats("paper")),
        ("  linear initial estimate (000 eqs 14–20, incl. building G)", *stats("init")),
        ("  start fitted to the measured planes (2 Gauss–Newton steps)", *stats("fit")),
        ("  from the fitted start: refinement, analytic (leastsq)", *stats("refine")),
        ("    the same through least_squares", *stats("refine_least_squares")),
        ("    finite differences (least_squares)", *stats("refine_fd")),
        ("  from the linear estimate: refinement, analytic (leastsq)", *stats("refine_linear")),
        ("    the same through least_squares", *stats("refine_linear_least_squares")),
        ("    finite differences (least_squares)", *stats("refine_linear_fd")),
        ("  linear estimate + finite-difference refinement", *stats("total_linear_fd")),
    ]
    print(f"Resection benchmark — 6 receivers (000 Table 2) at 9.7 m, σ = {SIGMA:g} rad")
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    if steal is not None:
        print(f"CPU time taken by the hypervisor during the timing: {steal:.0%}")
    print()
    print(f"{'operation':68s} {'median µs':>10s} {'p95 µs':>10s}")
    for name, med, p95 in rows:
        print(f"{name:68s} {med:10.0f} {p95:10.0f}")

    def ratio(slow, fast):
        return stats(slow)[0] / stats(fast)[0]

    # The issue's comparison: least_squares with finite differences from 000's linear
    # estimate (the "same initial estimate") against resect's refinement from it (plane fit,
    # then LM with the analytic Jacobian); and the whole of resect, which also validates the
    # input and computes covariance, condition and w-tests.
    speedups = {
        "fd_over_fit_and_refine": ratio("refine_linear_fd", "fit_and_refine"),
        "fd_over_fit_and_refine_least_squares": ratio(
            "refine_linear_fd", "fit_and_refine_least_squares"
        ),
        "fd_over_analytic_from_linear": ratio("refine_linear_fd", "refine_linear"),
        "linear_and_fd_over_resect": ratio("total_linear_fd", "so3"),
        # The Jacobian alone, like for like: both through least_squares from the fitted
        # start, where LM needs one step and its fixed cost is the larger share.
        "fd_over_analytic_fitted": ratio("refine_fd", "refine_least_squares"),
        # What calling lmder through leastsq saves.
        "resect_least_squares_over_resect": ratio("so3_least_squares", "so3"),
    }
    print()
    print("ratios of medians:")
    for label, key in (
        ("  FD from the linear estimate / plane fit + analytic", "fd_over_fit_and_refine"),
        ("    the same, analytic through least_squares", "fd_over_fit_and_refine_least_squares"),
        ("  FD / analytic, both from the linear estimate", "fd_over_analytic_from_linear"),
        ("  linear estimate + FD / the whole of resect", "linear_and_fd_over_resect"),
        (
            "  FD / analytic, both least_squares, fitted start",
            "fd_over_analytic_fitted",
        ),
        ("  resect through least_squares / resect", "resect_least_squares_over_resect"),
    ):
        print(f"{label:62s} {speedups[key]:5.2f}×")
    print()
    print(f"{'accuracy over ' + str(TRIALS) + ' trials':40s} {'probe RMS mm':>12s} {'/ CRB':>8s}")
    print(f"{'Cramér–Rao bound':40s} {bound:12.4f} {1.0:8.3f}")
    for m, label in (("so3", "SO(3), angle residuals"), ("paper", "000 penalty, plane distances")):
        print(f"{label:40s} {rms[m]:12.4f} {rms[m] / bound:8.3f}")
    print()
    print(
        f"batch: {BATCH} resections in {batch_s * 1e3:.0f} ms "
        f"({BATCH / batch_s:,.0f} per s, max {batch.iterations.max()} iterations)"
    )

    out = {
        "latency_us": {name.strip(): {"median": med, "p95": p95} for name, med, p95 in rows},
        "ratios": speedups,
        "cpu_steal_share": steal,
        "crb_probe_rms_mm": bound,
        "probe_rms_mm": rms,
        "batch": {"epochs": BATCH, "seconds": batch_s},
        "hard": hard,
        "coplanar": coplanar,
    }
    path = pathlib.Path(__file__).parent / "results" / "resection.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
