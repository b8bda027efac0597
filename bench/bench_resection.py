"""Resection benchmark: latency, accuracy against the Cramér–Rao bound, batch throughput.

Run: ``.venv/bin/python bench/bench_resection.py``. Prints a table and writes
``bench/results/resection.json``. The variants are timed interleaved, call by call, so that
machine load affects them alike; the ratios are what to compare across machines.
"""

from __future__ import annotations

import json
import pathlib
import platform
import time

import numpy as np

from core import resection as rs
from core.simulate import seed000_array, seed000_postures, seed000_transmitter, simulate_angles

SIGMA = 1e-5
CALLS = 1000
TRIALS = 1000
BATCH = 10_000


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


def main() -> None:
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

    names = ("so3", "paper", "init", "fit", "refine", "refine_fd", "total_fd")
    names += ("refine_linear", "refine_linear_fd", "total_linear_fd", "fit_and_refine")
    samples = {k: [] for k in names}
    for _ in range(CALLS):
        angles = simulate_angles(tx, array, pose, rng, sigma=SIGMA)
        obs = np.isfinite(angles)
        samples["so3"].append(timed(lambda a=angles: rs.resect(tx, array, a, sigma=SIGMA)))
        samples["paper"].append(
            timed(lambda a=angles: rs.resect(tx, array, a, sigma=SIGMA, method="paper"))
        )
        init_us = timed(lambda a=angles, o=obs: start(a, o))
        planes, R_lin, T_lin = start(angles, obs)
        fit_us = timed(lambda p=planes, R=R_lin, T=T_lin: fitted(p, R, T))
        R0, T0 = fitted(planes, R_lin, T_lin)
        samples["init"].append(init_us)
        samples["fit"].append(fit_us)
        refine_us = timed(
            lambda a=angles, p=planes, R=R0, T=T0: rs._refine_so3(tx, p, a, sig, R, T)
        )
        samples["refine"].append(refine_us)
        samples["fit_and_refine"].append(fit_us + refine_us)
        fd = timed(
            lambda a=angles, p=planes, R=R0, T=T0: rs._refine_so3(
                tx, p, a, sig, R, T, analytic=False
            )
        )
        samples["refine_fd"].append(fd)
        samples["total_fd"].append(init_us + fit_us + fd)
        # From 000's linear estimate alone (the start on main), which takes LM several steps.
        samples["refine_linear"].append(
            timed(lambda a=angles, p=planes, R=R_lin, T=T_lin: rs._refine_so3(tx, p, a, sig, R, T))
        )
        samples["total_linear_fd"].append(init_us)  # completed with the FD time below
        samples["refine_linear_fd"].append(
            timed(
                lambda a=angles, p=planes, R=R_lin, T=T_lin: rs._refine_so3(
                    tx, p, a, sig, R, T, analytic=False
                )
            )
        )

    samples["total_linear_fd"] = [
        a + b for a, b in zip(samples["total_linear_fd"], samples["refine_linear_fd"], strict=True)
    ]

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
        ("resect, SO(3) angle-domain (incl. linear initial estimate)", *stats("so3")),
        ("resect, 000 penalty formulation (incl. initial estimate)", *stats("paper")),
        ("  linear initial estimate (000 eqs 14–20, incl. building G)", *stats("init")),
        ("  start fitted to the measured planes (2 Gauss–Newton steps)", *stats("fit")),
        ("  refinement, analytic Jacobian (scipy's LM)", *stats("refine")),
        ("  refinement, finite-difference Jacobian (scipy's LM), same start", *stats("refine_fd")),
        ("  initial estimate + finite-difference refinement", *stats("total_fd")),
        ("  refinement from the linear estimate, analytic", *stats("refine_linear")),
        ("  refinement from the linear estimate, finite-difference", *stats("refine_linear_fd")),
        ("  linear estimate + finite-difference refinement", *stats("total_linear_fd")),
    ]
    print(f"Resection benchmark — 6 receivers (000 Table 2) at 9.7 m, σ = {SIGMA:g} rad")
    print(f"{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print()
    print(f"{'operation':66s} {'median µs':>10s} {'p95 µs':>10s}")
    for name, med, p95 in rows:
        print(f"{name:66s} {med:10.0f} {p95:10.0f}")
    # From 000's linear initial estimate (the issue's "same initial estimate"): resect's
    # refinement (plane fit, then least_squares with the analytic Jacobian) against
    # least_squares with finite differences.
    speedup_pipeline = stats("refine_linear_fd")[0] / stats("fit_and_refine")[0]
    speedup_linear = stats("refine_linear_fd")[0] / stats("refine_linear")[0]
    # The Jacobian alone: both least_squares runs from the fitted start, where LM needs one
    # step and its fixed cost (~0.15 ms here) is a larger share.
    speedup_refine = stats("refine_fd")[0] / stats("refine")[0]
    speedup_total = stats("total_fd")[0] / stats("so3")[0]
    # Finite differences from the linear estimate against the whole of resect, which also
    # validates the input and computes covariance, condition and w-tests.
    speedup_total_linear = stats("total_linear_fd")[0] / stats("so3")[0]
    print()
    print("speed-ups, medians, from 000's linear initial estimate:")
    for label, value in (
        ("  FD least_squares / plane fit + analytic least_squares", speedup_pipeline),
        ("  FD least_squares / analytic least_squares", speedup_linear),
        ("  linear estimate + FD / the whole of resect", speedup_total_linear),
    ):
        print(f"{label:62s} {value:5.1f}×")
    print("from the fitted start:")
    for label, value in (
        ("  FD least_squares / analytic least_squares", speedup_refine),
        ("  start + FD / the whole of resect", speedup_total),
    ):
        print(f"{label:62s} {value:5.1f}×")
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
        "latency_us": {name: {"median": med, "p95": p95} for name, med, p95 in rows},
        "speedup_from_linear_pipeline": speedup_pipeline,
        "speedup_refine": speedup_refine,
        "speedup_total": speedup_total,
        "speedup_refine_from_linear": speedup_linear,
        "speedup_total_from_linear": speedup_total_linear,
        "crb_probe_rms_mm": bound,
        "probe_rms_mm": rms,
        "batch": {"epochs": BATCH, "seconds": batch_s},
    }
    path = pathlib.Path(__file__).parent / "results" / "resection.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
