"""FieldCal against its peers: bitcraze cflib 0.1.34's Lighthouse positioning.

cflib estimates a pose from one base station with IPPE (infinitesimal plane-based pose
estimation, ``cflib.localization.ippe_cf``) and refines it with its least-squares geometry
solver (``LighthouseGeometrySolver``, ``scipy.optimize.least_squares``), on the ideal
Lighthouse-2 model: two fans tilted ∓30° from the rotor axis. The same model is a FieldCal
:class:`~core.instruments.transmitter.Transmitter` with plane normals (0, −1, ±tan 30°)/‖·‖
through the origin; the benchmark first checks that both predict the same sweep angles.

Scenes: a coplanar hexagonal plate (six receivers, r = 150 mm — the Lighthouse deck's flat
layout scaled to a receiver plate) and the seed-000 array (3-D, 000 Table 2), 2–30 m from the
transmitter, noise 1e-5, 2e-5 and 1e-4 rad per sweep angle. Both solvers get the same
angles. Figures per scene: single-pose median latency (FieldCal ``resect``, cflib IPPE + its
refinement), batch throughput (FieldCal ``resect_batch`` against cflib one pose at a time),
RMS probe error against the Cramér–Rao bound (from the angles' Jacobian at the true pose),
and failures: an exception, or a position more than 10 CRB standard deviations off.
cflib's IPPE needs coplanar points (and four of them: the deck's sensors), so it starts from
four receivers of each array and refines with all six; it is given the 3-D array too, and
its results are counted as they come.

cflib pins numpy ~2.2 and scipy ~1.14, so it lives in its own venv: ``make bench-peers``
creates ``.venv-bench`` with the ``bench`` extra and runs this file there. Without cflib this
prints how to run it and exits 0 (``make bench`` runs every bench with the program's venv).
Writes ``bench/results/peers.json``.
"""

from __future__ import annotations

import importlib.util
import sys

if importlib.util.find_spec("cflib") is None:
    print(
        "bench_peers: bitcraze cflib is not installed in this Python, so FieldCal cannot be "
        "compared with it here. Run `make bench-peers`: it creates .venv-bench with the "
        "optional `bench` extra (cflib==0.1.34, which pins numpy ~2.2 and scipy ~1.14) and "
        "runs this benchmark there."
    )
    sys.exit(0)

import json
import math
import pathlib
import platform
import time
import warnings

import numpy as np
from cflib.localization.lighthouse_bs_vector import (
    LighthouseBsVector,
    LighthouseBsVectors,
)
from cflib.localization.lighthouse_cf_pose_sample import (
    LhCfPoseSample,
    LhCfPoseSampleType,
    LhCfPoseSampleWrapper,
)
from cflib.localization.lighthouse_geometry_solution import (
    LighthouseGeometrySolution,
)
from cflib.localization.lighthouse_geometry_solver import (
    LighthouseGeometrySolver,
)

from core.errors import FieldCalError
from core.geometry.rotations import rodrigues
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter, wrap_angle
from core.scenes.seed000 import Pose, random_rotation, seed000_array
from core.station import resection as rs

TILT = math.pi / 6  # cflib's LighthouseBsVector.T: the fans' tilt from the rotor axis
# Poses per scene: fewer for the 3-D array, where cflib's refinement from a wrong IPPE start
# takes a tenth of a second or more per pose.
QUICK = "--quick" in sys.argv
TRIALS = {"coplanar": 20 if QUICK else 100, "3-D": 10 if QUICK else 40}
BATCH = 1000
CFLIB_BATCH = 30
NOISES = (1e-5, 2e-5, 1e-4)
RANGES_MM = ((2e3, 4e3), (8e3, 12e3), (25e3, 30e3))
WRONG_SIGMAS = 10.0


def lighthouse2() -> Transmitter:
    """cflib's ideal base station as a FieldCal transmitter: fan 1 at a1 = h − asin(q tan T),
    fan 2 at a2 = h + asin(q tan T) (q = z / ρ), both through the origin, turning
    counter-clockwise; the normals face the emitting side."""
    k = math.hypot(1.0, math.tan(TILT))
    normals = np.array([[0.0, -1.0, math.tan(TILT)], [0.0, -1.0, -math.tan(TILT)]]) / k
    return Transmitter(normals, np.zeros(2), rotation_sign=1, name="Lighthouse 2 (ideal)")


def hexagon_plate(radius: float = 150.0) -> ReceiverArray:
    angle = np.linspace(0.0, 2 * np.pi, 7)[:-1]
    return ReceiverArray(
        np.c_[radius * np.cos(angle), radius * np.sin(angle), np.zeros(6)],
        names=tuple(f"H{k}" for k in range(6)),
    )


def model_check(tx: Transmitter, rng) -> float:
    """Largest difference (rad) between FieldCal's and cflib's sweep angles of random points
    in front of the base station (x > 0, within ±50° of azimuth and ±40° of elevation)."""
    worst = 0.0
    for _ in range(2000):
        az, el = rng.uniform(-0.87, 0.87), rng.uniform(-0.7, 0.7)
        P = rng.uniform(500, 30e3) * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        ours = tx.predict_angles(P[None])[0]
        v = LighthouseBsVector.from_cart(P.tolist())
        theirs = np.array([v.lh_v2_angle_1, v.lh_v2_angle_2])
        worst = max(worst, float(np.abs(wrap_angle(ours - theirs)).max()))
    return worst


def facing_pose(rng, distance, coplanar: bool) -> Pose:
    """A pose in front of the base station (azimuth ±40°, elevation ±15°); a plate faces the
    transmitter within 45°."""
    az, el = rng.uniform(-0.7, 0.7), rng.uniform(-0.26, 0.26)
    direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    if coplanar:
        # Plate normal (array z) towards the transmitter, then a random tilt and turn.
        z = -direction
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        base = np.column_stack([x, np.cross(z, x), z])
        tilt_axis = rng.normal(size=3)
        tilt_axis -= tilt_axis @ z * z
        tilt_axis *= rng.uniform(0.0, math.radians(45)) / np.linalg.norm(tilt_axis)
        turn = rodrigues(z * rng.uniform(-math.pi, math.pi))
        R = rodrigues(tilt_axis) @ turn @ base
    else:
        R = random_rotation(rng)
    return Pose(R, distance * direction)


def crb_trace(tx, array, pose, sigma) -> float:
    """Trace of the probe block of the Cramér–Rao bound (mm²) at the true pose."""
    angles = tx.predict_angles(pose.apply(array.positions))
    _, J, _ = rs.linearize_poses(
        tx,
        array.positions,
        angles,
        np.full(angles.shape, 1.0 / sigma),
        pose.rotation,
        pose.translation,
    )
    J = J.reshape(-1, 6)
    return float(np.trace(np.linalg.inv(J.T @ J)[3:, 3:]))


# cflib's IPPE is written for the Lighthouse deck's four sensors (its _ippe.estT reshapes to
# four rows), so it starts from four receivers — a rectangle of the plate — and the
# refinement, which takes any number, uses all of them.
IPPE_RECEIVERS = [0, 1, 3, 4]


def cflib_resect(sensors_m: np.ndarray, angles: np.ndarray):
    """cflib's single-base-station estimate: IPPE on the projections, the better of its two
    solutions as the initial guess, then LighthouseGeometrySolver with the sample as the
    reference frame. Returns the probe (array origin) in the base-station frame in mm and
    whether the solver converged."""
    a = wrap_angle(angles)  # cflib's sweep angles are 0 straight ahead, in (−π, π]
    vectors = [LighthouseBsVector.from_lh2(float(a1), float(a2)) for a1, a2 in a]
    start = LhCfPoseSample({0: LighthouseBsVectors([vectors[k] for k in IPPE_RECEIVERS])})
    start.augment_with_ippe(sensors_m[IPPE_RECEIVERS])
    sample = LhCfPoseSample({0: LighthouseBsVectors(vectors)})
    wrapper = LhCfPoseSampleWrapper(sample, LhCfPoseSampleType.ORIGIN)
    solution = LighthouseGeometrySolution([wrapper])
    solution.bs_poses = {0: start.ippe_solutions[0].bs1}
    LighthouseGeometrySolver.solve([wrapper], sensors_m, solution)
    bs = solution.bs_poses[0]  # the base station in the array (CF) frame
    # P_array = R_bs P_bs + t_bs, so the array origin in the bs frame is −R_bsᵀ t_bs.
    return -bs.rot_matrix.T @ bs.translation * 1e3, bool(solution.has_converged)


def timed(fn):
    t = time.perf_counter_ns()
    out = fn()
    return (time.perf_counter_ns() - t) / 1e3, out


def run_scene(tx, array, coplanar, lo, hi, sigma, rng, trials) -> dict:
    x, sensors_m = array.positions, array.positions * 1e-3
    lat = {"fieldcal": [], "cflib": []}
    err2 = {"fieldcal": [], "cflib": []}
    fails = {"fieldcal": 0, "cflib": 0}
    bounds = []
    for _ in range(trials):
        while True:
            pose = facing_pose(rng, rng.uniform(lo, hi), coplanar)
            true = tx.predict_angles(pose.apply(x), unreachable="nan")
            if np.isfinite(true).all():
                break
        angles = np.mod(true + rng.normal(scale=sigma, size=true.shape), 2 * np.pi)
        bound = crb_trace(tx, array, pose, sigma)
        bounds.append(bound)
        limit = WRONG_SIGMAS * math.sqrt(bound)

        def fieldcal(a=angles):
            return rs.resect(tx, array, a, sigma=sigma).probe

        def peer(a=angles):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return cflib_resect(sensors_m, a)[0]

        # Interleaved, one call each, so that machine load affects both alike.
        for name, fn, refusals in (
            ("fieldcal", fieldcal, FieldCalError),
            ("cflib", peer, Exception),  # whatever cflib raises, it did not solve the pose
        ):
            try:
                us, probe = timed(fn)
            except refusals:
                fails[name] += 1
                continue
            lat[name].append(us)
            e2 = float(np.sum((probe - pose.translation) ** 2))
            if not math.isfinite(e2) or math.sqrt(e2) > limit:
                fails[name] += 1
            else:
                err2[name].append(e2)
    crb = math.sqrt(float(np.mean(bounds)))
    out = {"crb_rms_mm": crb, "trials": trials}
    for name in lat:
        rms = math.sqrt(float(np.mean(err2[name]))) if err2[name] else float("nan")
        out[name] = {
            "median_us": float(np.median(lat[name])) if lat[name] else float("nan"),
            "rms_mm": rms,
            "rms_over_crb": rms / crb,
            "failures": fails[name],
        }
    return out


def batch_throughput(tx, array, coplanar, lo, hi, sigma, rng) -> dict:
    """Poses per second: FieldCal's resect_batch over BATCH epochs of one still pose, and
    cflib one pose after another (it has no batch mode) over CFLIB_BATCH of them."""
    while True:
        pose = facing_pose(rng, 0.5 * (lo + hi), coplanar)
        true = tx.predict_angles(pose.apply(array.positions), unreachable="nan")
        if np.isfinite(true).all():
            break
    epochs = np.mod(true + rng.normal(scale=sigma, size=(BATCH, *true.shape)), 2 * np.pi)
    t = time.perf_counter()
    batch = rs.resect_batch(tx, array, epochs, sigma=sigma)
    ours = BATCH / (time.perf_counter() - t)
    sensors_m = array.positions * 1e-3
    n = CFLIB_BATCH
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for e in epochs[:n]:
            cflib_resect(sensors_m, e)
    theirs = n / (time.perf_counter() - t)
    return {"fieldcal_per_s": ours, "cflib_per_s": theirs, "converged": int(batch.converged.sum())}


def main() -> None:
    rng = np.random.default_rng(22)
    tx = lighthouse2()
    check = model_check(tx, rng)
    import cflib
    import scipy

    print("FieldCal against bitcraze cflib (Lighthouse 2, one base station), side by side")
    print(
        f"cflib {getattr(cflib, '__version__', '0.1.34')}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, Python {platform.python_version()}, "
        f"{platform.processor() or platform.machine()}"
    )
    print(
        f"model check: FieldCal's transmitter (normals (0, −1, ±tan 30°)) and cflib's "
        f"LighthouseBsVector agree to {check:.1e} rad over 2000 points"
    )
    if check > 1e-12:
        raise SystemExit("the two models disagree: the comparison would be meaningless")
    print()
    scenes = []
    arrays = (("coplanar", hexagon_plate(), True), ("3-D", seed000_array(), False))
    header = (
        f"{'array':9s} {'range m':>8s} {'σ rad':>7s} {'FieldCal µs':>12s} {'cflib µs':>9s} "
        f"{'speed-up':>9s} {'CRB mm':>8s} {'FC/CRB':>7s} {'cflib/CRB':>9s} "
        f"{'FC fail':>8s} {'cflib fail':>10s}"
    )
    print(
        f"{TRIALS['coplanar']} poses per coplanar scene, {TRIALS['3-D']} per 3-D scene; "
        f"failure: an exception or > {WRONG_SIGMAS:g} CRB σ off; µs: medians, interleaved"
    )
    print(header)
    for label, array, coplanar in arrays:
        for lo, hi in RANGES_MM:
            for sigma in NOISES:
                r = run_scene(tx, array, coplanar, lo, hi, sigma, rng, TRIALS[label])
                fc, cf = r["fieldcal"], r["cflib"]
                speedup = cf["median_us"] / fc["median_us"]
                print(
                    f"{label:9s} {lo / 1e3:3.0f}–{hi / 1e3:<4.0f} {sigma:7.0e} "
                    f"{fc['median_us']:12.0f} {cf['median_us']:9.0f} {speedup:8.1f}× "
                    f"{r['crb_rms_mm']:8.3f} {fc['rms_over_crb']:7.3f} "
                    f"{cf['rms_over_crb']:9.3f} {fc['failures']:8d} {cf['failures']:10d}"
                )
                scenes.append(
                    {"array": label, "range_mm": [lo, hi], "sigma": sigma, "speedup": speedup, **r}
                )
    print()
    print(f"batch throughput, σ = 2e-5 rad ({BATCH} epochs of one still pose for FieldCal)")
    print(f"{'array':9s} {'range m':>8s} {'FieldCal /s':>12s} {'cflib /s':>9s} {'ratio':>7s}")
    batches = []
    for label, array, coplanar in arrays:
        for lo, hi in RANGES_MM:
            b = batch_throughput(tx, array, coplanar, lo, hi, 2e-5, rng)
            print(
                f"{label:9s} {lo / 1e3:3.0f}–{hi / 1e3:<4.0f} {b['fieldcal_per_s']:12,.0f} "
                f"{b['cflib_per_s']:9,.0f} {b['fieldcal_per_s'] / b['cflib_per_s']:6.0f}×"
            )
            batches.append({"array": label, "range_mm": [lo, hi], **b})
    coplanar_speedups = [s["speedup"] for s in scenes if s["array"] == "coplanar"]
    print()
    print(
        f"single-pose speed-up on the coplanar plate (where cflib applies): median "
        f"{np.median(coplanar_speedups):.1f}×, range {min(coplanar_speedups):.1f}–"
        f"{max(coplanar_speedups):.1f}× (goal ≥ 20×)"
    )
    path = pathlib.Path(__file__).parent / "results" / "peers.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(
        json.dumps({"model_check_rad": check, "scenes": scenes, "batch": batches}, indent=2)
    )


if __name__ == "__main__":
    main()
