"""The acceptance scene of seed 001 (Hao et al. 2021, §V.A, Tables I–VIII), always seeded.

Table I: two transmitters with the same internal parameters, T1 at the origin and T2 10 m
along X, both with attitude 0 — so the world frame of the table *is* 001's gauge (T1's
origin and axes, X towards T2). The calibration frame has six receivers whose fifteen
distances Table I lists; they are the corners of a 400 mm × 600 mm grid in the plane
Y = 10 m, which is what the coordinate-constraint scheme's R1–R5 (plus R6, implied by the
distances) spell out. The test receivers are the six positions of Table V.

**Scan-angle error.** Table I gives "15 + 0×randn" with the unit printed as degrees; the
issue fixes the unit as arc-seconds (15° would put the receivers metres off, and the
tables show about 1 mm). 001 models the system's errors as errors of θ1 and θ2 only
(§V.A), so FieldCal reads the constant part as a bias added to *both* scan angles of
*every* transmitter, and ``rand`` (§V.A.3: 15″ + 5″×rand) as MATLAB's rand, uniform on
[0, 1) — the footnote defines randn for a normal deviate, so rand is the other MATLAB
generator. Two consequences the paper does not draw, which :mod:`bench.bench_network`
measures:

* A bias common to θ1 and θ2 is a turn of the head: it is indistinguishable from a
  rotation of the transmitter about its axis. A calibration that estimates the poses
  absorbs it completely, and positions computed with the calibrated stations carry no
  error from it. Positions computed with the *true* stations do: about 0.9 mm at the
  test receivers, the size of the errors of 001's Tables III and V.
* 15″ + 5″×rand is bounded: it contains no gross error, so a robust estimator has
  nothing to reject in it. The gross-error experiment therefore adds explicit
  interference (:class:`Interference`) on top, and says so.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from scipy.spatial.transform import Rotation

from core.instruments.transmitter import Transmitter
from core.network.calibration import calibrate_network, network_problem
from core.network.intersection import intersect
from core.network.stations import Station
from core.units import ARCSEC

DEG = np.pi / 180

#: 001 Table I internal parameters, shared by T1 and T2: φ1, φ2, θoff (rad), Δz (mm).
TABLE_I_INTERNAL = (45 * DEG, -45 * DEG, -90 * DEG, 0.1)
#: Table I station positions (mm); both attitudes are zero.
TABLE_I_POSITIONS = ((0.0, 0.0, 0.0), (10000.0, 0.0, 0.0))

#: The calibration frame R1–R6 (mm): R1–R5 from Table I's coordinate scheme, R6 completing
#: the 400 × 600 grid that the distance scheme describes.
TABLE_I_FRAME = (
    (5000.0, 10000.0, 100.0),
    (4600.0, 10000.0, 100.0),
    (5000.0, 10000.0, 400.0),
    (4600.0, 10000.0, 400.0),
    (5000.0, 10000.0, 700.0),
    (4600.0, 10000.0, 700.0),
)

#: Table I's distance constraint scheme d_ij (mm), receivers numbered from 1 as printed.
TABLE_I_DISTANCES = {
    (1, 2): 400.00,
    (1, 3): 300.00,
    (1, 4): 500.00,
    (1, 5): 600.00,
    (1, 6): 721.11,
    (2, 3): 500.00,
    (2, 4): 300.00,
    (2, 5): 721.11,
    (2, 6): 600.00,
    (3, 4): 400.00,
    (3, 5): 300.00,
    (3, 6): 500.00,
    (4, 5): 500.00,
    (4, 6): 300.00,
    (5, 6): 400.00,
}

#: Test receivers: the six distinct true positions of Table V (mm).
TABLE_V_RECEIVERS = (
    (5000.0, 10000.0, 100.0),
    (4600.0, 10000.0, 100.0),
    (5000.0, 10000.0, 400.0),
    (4600.0, 10000.0, 1000.0),
    (5000.0, 10000.0, 4600.0),
    (4600.0, 10000.0, 700.0),
)

#: §V.A.3's fixed receiver ("R6").
SECTION_VA3_RECEIVER = (4600.0, 10000.0, 700.0)

# 001's printed results, for side-by-side reports (mm unless stated).
PAPER_TABLE_III_TOTAL_ME = {"theoretical": 1.10, "distance": 1.12, "coordinates": 1.11}
PAPER_TABLE_V_TOTAL_ME = {"lm": 1.12, "pso": 1.11}
PAPER_TABLE_VI_ITERATIONS = {"lm": 5, "pso": 3}
PAPER_TABLE_VII = {"mle": (0.99, 0.20), "lse": (1.15, 0.32)}  # (ME, STD)
PAPER_TABLE_VIII = {"mle": (0.46, 0.93), "lse": (0.55, 1.11)}  # (total space, Y = 10 m)


def table_i_transmitter(name: str = "") -> Transmitter:
    return Transmitter.from_inclinations(*TABLE_I_INTERNAL, name=name)


def table_i_stations() -> tuple[Station, Station]:
    """The true stations of Table I (world = 001's gauge)."""
    return tuple(
        Station(table_i_transmitter(f"T{k + 1}"), np.eye(3), np.array(p))
        for k, p in enumerate(TABLE_I_POSITIONS)
    )


def table_i_frame() -> np.ndarray:
    return np.array(TABLE_I_FRAME)


def frame_distance_pairs() -> list[tuple[int, int, float]]:
    """Table I's distances as (i, j, d) with 0-based receiver indices."""
    return [(i - 1, j - 1, d) for (i, j), d in TABLE_I_DISTANCES.items()]


@dataclass(frozen=True)
class ScanAngleError:
    """001's scan-angle error: ``constant + random × draw`` arc-seconds on θ1 and θ2.

    ``distribution`` is "normal" (randn) or "uniform" (rand, on [0, 1)).
    """

    constant_arcsec: float = 15.0
    random_arcsec: float = 0.0
    distribution: str = "normal"

    def apply(self, angles: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        angles = np.asarray(angles, dtype=float)
        if self.distribution == "normal":
            draw = rng.standard_normal(angles.shape)
        elif self.distribution == "uniform":
            draw = rng.random(angles.shape)
        else:
            raise ValueError(f"unknown distribution {self.distribution!r}")
        error = (self.constant_arcsec + self.random_arcsec * draw) * ARCSEC
        return np.mod(angles + error, 2 * np.pi)


#: Table I's calibration experiments: 15″ + 0×randn.
TABLE_I_ERROR = ScanAngleError(15.0, 0.0, "normal")
#: §V.A.3 and the whole-space maps: 15″ + 5″×rand.
SECTION_VA3_ERROR = ScanAngleError(15.0, 5.0, "uniform")


@dataclass(frozen=True)
class Interference:
    """Gross errors on top of a scan-angle error: each angle is hit with ``probability`` by
    an extra ±U(low, high) arc-seconds (a shaken transmitter, a reflection)."""

    probability: float = 0.05
    low_arcsec: float = 20.0
    high_arcsec: float = 100.0

    def apply(self, angles: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        hit = rng.random(np.shape(angles)) < self.probability
        size = rng.uniform(self.low_arcsec, self.high_arcsec, np.shape(angles))
        sign = rng.choice([-1.0, 1.0], size=np.shape(angles))
        return np.mod(angles + hit * sign * size * ARCSEC, 2 * np.pi), hit


def observe(stations, points: np.ndarray) -> np.ndarray:
    """True scan angles (S, N, 2) of world points; NaN where a fan does not reach."""
    return np.stack([s.predict_angles(np.asarray(points, dtype=float)) for s in stations])


def all_pairs(n: int):
    return list(combinations(range(n), 2))


# ---------------------------------------------------------------------------- a larger network
@dataclass(frozen=True, eq=False)
class HallNetwork:
    """A simulated production hall: stations around the walls, scale bars in the middle.

    ``stations`` are the true ones; ``points`` (M, 3) the receivers (two per bar, mm);
    ``distances`` (i, j, mm) the bars' lengths; ``visible`` (S, M) which receivers each
    station sees. World frame: 001's gauge of the true stations (T1 at the origin).
    """

    stations: tuple[Station, ...]
    points: np.ndarray
    distances: tuple[tuple[int, int, float], ...]
    visible: np.ndarray

    def angles(self, rng: np.random.Generator, sigma: float = 0.0) -> np.ndarray:
        """Scan angles (S, M, 2) with white noise ``sigma`` (rad); NaN where not visible."""
        theta = observe(self.stations, self.points)
        theta = theta + rng.normal(scale=sigma, size=theta.shape) if sigma else theta
        return np.where(self.visible[..., None], np.mod(theta, 2 * np.pi), np.nan)


def hall_network(
    rng: np.random.Generator,
    *,
    transmitters: int = 6,
    bars: int = 100,
    bar_length: float = 1000.0,
    size=(20000.0, 14000.0, 3000.0),
    occlusion: float = 0.1,
) -> HallNetwork:
    """Stations spread along the walls of a hall ``size`` (mm), 1.5 m high, facing its
    centre with sub-degree tilts and their own internal parameters; ``bars`` scale bars of
    ``bar_length`` at random places and directions in the inner volume; each line of sight
    blocked with probability ``occlusion`` (never below two stations per receiver)."""
    L, W, H = size
    centre = np.array([L / 2, W / 2, 1500.0])
    angle = np.linspace(0.0, 2 * np.pi, transmitters, endpoint=False) + rng.uniform(0, 0.3)
    positions = np.c_[
        centre[0] + 0.45 * L * np.cos(angle),
        centre[1] + 0.45 * W * np.sin(angle),
        np.full(transmitters, 1500.0) + rng.uniform(-200, 200, transmitters),
    ]
    stations = []
    for k in range(transmitters):
        tx = Transmitter.from_inclinations(
            (45 + rng.uniform(-0.5, 0.5)) * DEG,
            (-45 + rng.uniform(-0.5, 0.5)) * DEG,
            (-90 + rng.uniform(-0.5, 0.5)) * DEG,
            rng.uniform(-0.3, 0.3),
            name=f"T{k + 1}",
        )
        heading = np.arctan2(*(centre - positions[k])[1::-1]) + rng.uniform(-0.5, 0.5)
        tilt = rng.uniform(-0.5, 0.5, 2) * DEG
        R = _rotation_xyz(tilt[0], tilt[1], heading)
        stations.append(Station(tx, R, positions[k]))
    middle = np.array([L / 2, W / 2, H / 2 + 200.0])
    spread = np.array([0.3 * L, 0.3 * W, 0.35 * H])
    ends = middle + rng.uniform(-1, 1, (bars, 3)) * spread
    direction = rng.normal(size=(bars, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    points = np.concatenate([ends, ends + bar_length * direction])
    pairs = tuple((b, bars + b, bar_length) for b in range(bars))
    # Express everything in 001's gauge of the true stations.
    t1, z = stations[0].translation, stations[0].rotation[:, 2]
    x = stations[1].translation - t1
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    R_w = np.array([x, np.cross(z, x), z])
    stations = tuple(
        Station(s.transmitter, R_w @ s.rotation, R_w @ (s.translation - t1)) for s in stations
    )
    points = (points - t1) @ R_w.T
    reachable = np.isfinite(observe(stations, points)).all(axis=2)
    visible = reachable & (rng.random(reachable.shape) >= occlusion)
    for m in np.flatnonzero(visible.sum(axis=0) < 2):
        visible[:, m] = reachable[:, m]
    return HallNetwork(stations, points, pairs, visible)


def _rotation_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    return Rotation.from_euler("xyz", [rx, ry, rz]).as_matrix()


# ---------------------------------------------------------------------------- 001's experiments
def paper_statistics(errors: np.ndarray) -> dict:
    """001 eqs 43–46 on signed errors (n, 3): ME per axis of |ΔR|, total ME (mean Δd of
    eq 44), and the "STD" of eqs 45–46 — √(Σ ΔR²)/n per axis, as printed (it is the RMS
    divided by √n, not a standard deviation), combined by eq 46."""
    a = np.abs(np.asarray(errors, dtype=float))
    n = len(a)
    per_axis_std = np.sqrt(np.sum(a**2, axis=0)) / n
    return {
        "me": a.mean(axis=0),
        "total_me": float(np.mean(np.linalg.norm(a, axis=1))),
        "std": per_axis_std,
        "total_std": float(np.sqrt(np.sum(per_axis_std**2))),
    }


@dataclass(frozen=True, eq=False)
class CalibrationExperiment:
    """One calibration of Table I's scene and the positioning of Table V's receivers."""

    scheme: str
    algorithm: str
    internal: str
    calibration: object  # NetworkCalibration
    test_points: np.ndarray
    errors: np.ndarray  # (6, 3) positioned − true, with the calibrated stations (LSE, eq 15)
    errors_true_stations: np.ndarray  # the same with Table I's true stations (001's Error1)
    seconds: float


def calibration_experiment(
    scheme: str = "distance",
    algorithm: str = "lm",
    *,
    internal="none",
    error: ScanAngleError = TABLE_I_ERROR,
    sigma: float = 1e-5,
    seed: int = 0,
    swarm=None,
) -> CalibrationExperiment:
    """001 §V.A.1–2: calibrate Table I's frame (distance or coordinate scheme) with ``error``
    on the scan angles, then position Table V's receivers with 001's LSE (eq 15) from
    angles carrying the same error. ``internal="all"`` is 001's choice; it is determined
    only in theory for this frame, so it is solved with ``allow_weak``."""
    rng = np.random.default_rng(seed)
    stations = table_i_stations()
    frame = table_i_frame()
    angles = error.apply(observe(stations, frame), rng)
    if scheme == "distance":
        problem = network_problem(
            [s.transmitter for s in stations],
            angles,
            sigma=sigma,
            distances=frame_distance_pairs(),
            internal=internal,
        )
    elif scheme == "coordinates":
        problem = network_problem(
            [s.transmitter for s in stations],
            angles,
            sigma=sigma,
            known_points=[(m, TABLE_I_FRAME[m]) for m in range(5)],
            internal=internal,
        )
    else:
        raise ValueError(f"unknown scheme {scheme!r}")
    started = time.perf_counter()
    cal = calibrate_network(problem, algorithm=algorithm, allow_weak=True, swarm=swarm, rng=seed)
    seconds = time.perf_counter() - started
    tests = np.array(TABLE_V_RECEIVERS)
    test_angles = error.apply(observe(stations, tests), rng)
    positioned = intersect(cal.stations, test_angles, method="linear", sigma=sigma).points
    with_true = intersect(stations, test_angles, method="linear", sigma=sigma).points
    return CalibrationExperiment(
        scheme,
        algorithm,
        str(internal),
        cal,
        tests,
        positioned - tests,
        with_true - tests,
        seconds,
    )


@dataclass(frozen=True, eq=False)
class RepeatedPointExperiment:
    """001 §V.A.3: one receiver measured ``epochs`` times; Δd per epoch and estimator."""

    distances: dict  # estimator name → (epochs,) Δd in mm
    unresolved: np.ndarray  # (epochs,) epochs the robust estimate flagged
    hit: np.ndarray  # (epochs,) epochs with at least one gross error

    def me_std(self, name: str, accepted_only: bool = False) -> tuple[float, float]:
        d = self.distances[name]
        if accepted_only:
            d = d[~self.unresolved]
        return float(np.mean(d)), float(np.std(d, ddof=1))


def repeated_point_experiment(
    stations,
    *,
    epochs: int = 100,
    error: ScanAngleError = SECTION_VA3_ERROR,
    interference: Interference | None = Interference(),
    seed: int = 1,
) -> RepeatedPointExperiment:
    """§V.A.3: angles simulated from Table I's true stations, positioned with ``stations``
    (calibrated, or the true ones): Δd of 001's LSE (eq 15), its MLE (eq 41 with IGG),
    FieldCal's angle-domain ML, and ML with IGG, epoch by epoch."""
    rng = np.random.default_rng(seed)
    point = np.array([SECTION_VA3_RECEIVER])
    angles = np.repeat(observe(table_i_stations(), point), epochs, axis=1)  # (S, epochs, 2)
    angles = error.apply(angles, rng)
    hit = np.zeros(angles.shape, dtype=bool)
    if interference is not None:
        angles, hit = interference.apply(angles, rng)
    sigma = (
        error.random_arcsec / np.sqrt(12) * ARCSEC
        if error.distribution == "uniform"
        else (max(error.random_arcsec, 1.0) * ARCSEC)
    )
    runs = {
        "LSE (eq 15)": intersect(stations, angles, method="linear", sigma=sigma),
        "MLE (eq 41, IGG)": intersect(stations, angles, "igg", method="linear", sigma=sigma),
        "ML (angles)": intersect(stations, angles, sigma=sigma),
        "ML + IGG": intersect(stations, angles, "igg", sigma=sigma),
    }
    distances = {k: np.linalg.norm(r.points - point, axis=1) for k, r in runs.items()}
    return RepeatedPointExperiment(distances, runs["ML + IGG"].unresolved, hit.any(axis=(0, 2)))


@dataclass(frozen=True, eq=False)
class WholeSpaceExperiment:
    """001 Fig. 8–9 / Table VIII: Δd over a grid filling the 10 m cube."""

    points: np.ndarray  # (N, 3) grid points used
    errors: dict  # estimator → (N,) Δd mm
    excluded: int  # grid points no fan pair reaches or that cannot be intersected

    def mean_error(self, name: str, plane_y: float | None = None) -> float:
        d = self.errors[name]
        if plane_y is not None:
            d = d[np.isclose(self.points[:, 1], plane_y)]
        return float(np.nanmean(d))


def whole_space_experiment(
    stations,
    *,
    step: float = 500.0,
    z_range=(-5000.0, 5000.0),
    error: ScanAngleError = SECTION_VA3_ERROR,
    seed: int = 2,
) -> WholeSpaceExperiment:
    """Δd at every grid point of X ∈ [0, 10] m, Y ∈ (0, 10] m, Z in ``z_range`` (one angle
    draw per point, simulated from Table I's true stations and positioned with
    ``stations``), for 001's LSE and MLE (eq 41 with IGG) and FieldCal's ML. 001 gives
    the cube's size but not its placement; the transmitters stand at its mid-height here,
    and Y = 0 (the baseline, where the two transmitters' planes cannot meet) is left out."""
    rng = np.random.default_rng(seed)
    axis = np.arange(0.0, 10000.0 + step / 2, step)
    z = np.arange(z_range[0], z_range[1] + step / 2, step)
    X, Y, Z = np.meshgrid(axis, axis[1:], z, indexing="ij")
    grid = np.c_[X.ravel(), Y.ravel(), Z.ravel()]
    true_angles = observe(table_i_stations(), grid)
    reach = np.isfinite(true_angles).all(axis=(0, 2))
    grid, true_angles = grid[reach], true_angles[:, reach]
    angles = error.apply(true_angles, rng)
    sigma = error.random_arcsec / np.sqrt(12) * ARCSEC
    runs = {
        "LSE (eq 15)": intersect(stations, angles, method="linear", sigma=sigma),
        "MLE (eq 41, IGG)": intersect(stations, angles, "igg", method="linear", sigma=sigma),
        "ML (angles)": intersect(stations, angles, sigma=sigma),
    }
    determined = runs["LSE (eq 15)"].determined
    errors = {
        k: np.linalg.norm(r.points[determined] - grid[determined], axis=1) for k, r in runs.items()
    }
    excluded = int((~reach).sum() + (~determined).sum())
    return WholeSpaceExperiment(grid[determined], errors, excluded)
