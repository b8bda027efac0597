"""Simulated scenes for tests, benchmarks and the demo — always seeded.

The seed-000 scene reproduces Xiong & Bai (2020): the transmitter of Table 1, the receiver
array of Table 2, and the four postures of Table 3. Table 3 lists ``array_from_tx`` (its
translation is the transmitter origin in the array frame, |t| ≈ 9.735 m for every posture,
and −Rᵀt reproduces Table 4's coordinates), so the true poses here are its inverses, with the
printed rotations projected onto SO(3) (they were solved with a penalty and are orthonormal
only to ~1e-4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.capture.events import FLAG_PLANE1_MISSING, FLAG_PLANE2_MISSING, MISSING_TICK, empty_events
from core.docking.transform import Helmert
from core.geometry.rotations import project_to_rotation
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter, rot_z

# 000 Table 1: plane parameters of the verification transmitter (d in mm).
SEED000_PLANES = {
    "n1": (0.0, -0.432757, 0.901510),
    "d1": 0.0,
    "n2": (-0.757457, 0.00227, 0.652880),
    "d2": 0.166872,
}

# 000 Table 2: calibrated receiver array (mm), probe at the origin.
SEED000_ARRAY = {
    "P0": (0.00, 0.00, -943.99),
    "P1": (356.30, 0.00, -771.45),
    "P2": (-221.69, -277.46, -771.68),
    "P3": (193.48, -9.92, -442.30),
    "P4": (-112.68, -157.93, -441.85),
    "P5": (0.41, -0.05, -371.92),
}

# 000 Table 3: r1..r9 and t1..t3 of the four postures (array_from_tx, see module docstring).
SEED000_TABLE3 = (
    (
        -0.87051125,
        0.45422411,
        0.18944815,
        0.32510523,
        0.81972864,
        -0.47154174,
        -0.36948175,
        -0.34889166,
        -0.86125362,
        7862.72,
        -4845.74,
        3074.98,
    ),
    (
        -0.79116910,
        0.45022282,
        0.41394549,
        0.53599181,
        0.83638869,
        0.11474707,
        -0.29455764,
        0.31265615,
        -0.90304030,
        7366.73,
        -6228.05,
        1337.52,
    ),
    (
        -0.77006598,
        0.51670999,
        -0.37417830,
        0.61074966,
        0.76657725,
        -0.19835402,
        0.18434507,
        -0.38127457,
        -0.90589527,
        6177.68,
        -7190.85,
        -2220.50,
    ),
    (
        -0.71680738,
        0.58164049,
        -0.38455397,
        0.68063671,
        0.70342008,
        -0.20477787,
        0.15139587,
        -0.40852700,
        -0.90010200,
        5561.38,
        -7774.33,
        -1858.96,
    ),
)

# 000 Table 4: measured X, Y, Z per posture and the average row (mm).
SEED000_TABLE4 = (
    (9556.1, 1473.6, -1126.2),
    (9560.5, 1474.2, -1126.9),
    (9558.4, 1473.7, -1126.3),
    (9559.5, 1474.4, -1126.6),
)
SEED000_TABLE4_AVERAGE = (9558.6, 1474.0, -1126.5)


def seed000_transmitter() -> Transmitter:
    p = SEED000_PLANES
    return Transmitter.from_normals(
        np.array(p["n1"]) / np.linalg.norm(p["n1"]),
        np.array(p["n2"]) / np.linalg.norm(p["n2"]),
        p["d1"],
        p["d2"],
        name="000 Table 1",
    )


def seed000_array(position_sigma: float = 0.0) -> ReceiverArray:
    return ReceiverArray(
        np.array(list(SEED000_ARRAY.values())), tuple(SEED000_ARRAY), position_sigma
    )


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``to_from_from``: ``p_to = rotation @ p_from + translation``."""

    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points) @ self.rotation.T + self.translation

    def inverse(self) -> Pose:
        return Pose(self.rotation.T, -self.rotation.T @ self.translation)


def seed000_postures() -> list[Pose]:
    """The four true ``tx_from_array`` postures of 000 Table 3 (inverted, orthonormalized).

    The probe of all four is the same nest point to within the table's rounding (≈ 2 mm).
    """
    poses = []
    for row in SEED000_TABLE3:
        R_array_from_tx = project_to_rotation(np.array(row[:9]).reshape(3, 3))
        t = np.array(row[9:])
        poses.append(Pose(R_array_from_tx, t).inverse())
    return poses


def seed000_nest_postures() -> tuple[np.ndarray, list[Pose]]:
    """Four postures with the probe on exactly one nest point — the Table 3 rotations with
    their translations replaced by the Table 4 average (the simulated "true value")."""
    nest = np.array(SEED000_TABLE4_AVERAGE)
    return nest, [Pose(p.rotation, nest.copy()) for p in seed000_postures()]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def perturb_rotation(rotation: np.ndarray, angle_rad: float, rng: np.random.Generator):
    """``rotation`` turned by ``angle_rad`` about a random axis (on the left)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    dR = np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K
    return dR @ rotation


def simulate_angles(
    tx: Transmitter,
    array: ReceiverArray,
    pose: Pose,
    rng: np.random.Generator,
    *,
    sigma: float = 0.0,
    epochs: int | None = None,
    geometry_sigma: float = 0.0,
    dropout: float = 0.0,
    gross_error_rate: float = 0.0,
    gross_error_size: float = 1e-3,
    unreachable: str = "raise",
) -> np.ndarray:
    """Scan angles (N, 2) — or (epochs, N, 2) — of the array's receivers in a pose.

    Args:
        sigma: angle noise (rad), white per observation and epoch.
        geometry_sigma: error (mm) of the true receiver positions against the nominal array:
            one draw per call, shared by all epochs (a mis-calibrated array).
        dropout: probability that an observation is lost (NaN).
        gross_error_rate: probability that an observation carries a gross error of
            ``±gross_error_size`` rad (a reflection, a blocked fan).
        unreachable: "raise" or "nan" for receivers the fans cannot reach in this pose.
    """
    x = array.positions + rng.normal(scale=geometry_sigma, size=array.positions.shape)
    true = tx.predict_angles(pose.apply(x), unreachable=unreachable)
    shape = true.shape if epochs is None else (epochs, *true.shape)
    theta = np.broadcast_to(true, shape) + (rng.normal(scale=sigma, size=shape) if sigma else 0.0)
    if gross_error_rate:
        hit = rng.random(shape) < gross_error_rate
        theta = theta + hit * rng.choice([-1.0, 1.0], size=shape) * gross_error_size
    if dropout:
        theta = np.where(rng.random(shape) < dropout, np.nan, theta)
    return np.mod(theta, 2 * np.pi)


def simulate_sweep_events(
    tx: Transmitter,
    points_tx: np.ndarray,
    rng: np.random.Generator,
    *,
    revolutions: int,
    period_s: float = 0.02,
    tick_hz: float = 100e6,
    start_s: float = 1.0,
    first_revolution: int = 0,
    transmitter_id: int = 0,
    receiver_ids=None,
    timing_jitter_s: float = 10e-9,
    period_drift_ppm_per_s: float = 0.0,
    dropout: float = 0.0,
    blocked: dict | None = None,
    gross_error_rate: float = 0.0,
    gross_error_s: float = 2e-6,
    host_latency_s: float = 0.002,
    first_strobe_s: np.ndarray | None = None,
) -> np.ndarray:
    """Sweep events of receivers at ``points_tx`` (N, 3) for consecutive revolutions.

    The timing model is that of 000 eq 4 / 003 eqs 3 and 5: a strobe at t0 each revolution,
    fan j crossing at t0 + θ_j T / 2π. Every time a receiver measures carries white timing
    jitter (003 Table 1 has 10 ns) and is rounded to the clock's ticks. A receiver's next
    strobe (``t0_next``) is the same detection as its next revolution's ``t0``.

    Args:
        period_drift_ppm_per_s: the head slowing down (> 0) or speeding up, in ppm of the
            period per second.
        dropout: probability that a fan's crossing is missed (that time becomes missing).
        blocked: ``{receiver_index: (from_s, to_s)}`` — the receiver sees nothing between
            those times (someone walking through the beam).
        gross_error_rate: probability that a crossing is timed off by ``±gross_error_s``
            (a reflection).
        first_strobe_s: (N,) strobe times (s) the receivers detected at the start of the
            first revolution, NaN where unknown — the previous call's last ``t0_next`` — so
            that consecutive calls chain into one stream (the device simulator does this).
    Returns a structured array of ``SWEEP_EVENT_DTYPE``, ordered by revolution.
    """
    P = np.asarray(points_tx, dtype=float).reshape(-1, 3)
    n = len(P)
    ids = np.arange(n) if receiver_ids is None else np.asarray(receiver_ids)
    theta = tx.predict_angles(P, unreachable="nan")  # (N, 2)
    k = np.arange(revolutions + 1)
    # Strobe times with a period that drifts linearly in time.
    periods = period_s * (1.0 + period_drift_ppm_per_s * 1e-6 * (k * period_s))
    t0_true = start_s + np.concatenate([[0.0], np.cumsum(periods[:-1])])
    strobe = t0_true[None, :] + rng.normal(scale=timing_jitter_s, size=(n, len(k)))
    if first_strobe_s is not None:
        known = np.isfinite(first_strobe_s)
        strobe[known, 0] = np.asarray(first_strobe_s, dtype=float)[known]
    crossings = (
        t0_true[None, :-1, None] + theta[:, None, :] / (2 * np.pi) * periods[None, :-1, None]
    )
    crossings = crossings + rng.normal(scale=timing_jitter_s, size=crossings.shape)
    if gross_error_rate:
        hit = rng.random(crossings.shape) < gross_error_rate
        crossings = crossings + hit * rng.choice([-1.0, 1.0], size=crossings.shape) * gross_error_s
    if dropout:
        crossings = np.where(rng.random(crossings.shape) < dropout, np.nan, crossings)
    seen = np.ones((n, revolutions), dtype=bool)
    for index, (t_from, t_to) in (blocked or {}).items():
        seen[index] &= ~((t0_true[:-1] >= t_from) & (t0_true[:-1] < t_to))

    events = empty_events(n * revolutions)
    events = events.reshape(revolutions, n)  # revolution-major order, as a stream arrives
    events["transmitter"] = transmitter_id
    events["receiver"] = ids[None, :]
    events["revolution"] = (first_revolution + k[:-1, None]) % 2**32

    def ticks(seconds):
        out = np.full(seconds.shape, MISSING_TICK, dtype=np.int64)
        finite = np.isfinite(seconds)
        out[finite] = np.round(seconds[finite] * tick_hz).astype(np.int64)
        return out

    events["t0"] = ticks(strobe[:, :-1].T)
    events["t0_next"] = ticks(strobe[:, 1:].T)
    events["t1"] = ticks(crossings[:, :, 0].T)
    events["t2"] = ticks(crossings[:, :, 1].T)
    events["quality"] = 200
    events["host_time"] = (t0_true[1:] + host_latency_s)[:, None]
    events = events[seen.T]
    events["flags"] |= np.where(events["t1"] == MISSING_TICK, FLAG_PLANE1_MISSING, 0).astype(
        np.uint8
    )
    events["flags"] |= np.where(events["t2"] == MISSING_TICK, FLAG_PLANE2_MISSING, 0).astype(
        np.uint8
    )
    return events.reshape(-1)


# 000 Table 5: the transform from the single-station (RASS) frame to the total-station (RTS)
# frame, read as position-vector angles in rad (the paper does not state the order), K the
# scale factor; and Table 6's RTS coordinates of the 11 check points (mm).
SEED000_TABLE5 = {
    "translation_mm": (113526.6, 97152.5, 8704.9),
    "angles_rad": (-0.0240148, -0.028201, 0.889006),
    "scale": 0.99880,
}
SEED000_TABLE6_RTS = (
    (106367.8, 103597.0, 10061.9),
    (106166.7, 105443.3, 10060.8),
    (106156.3, 106285.1, 10071.0),
    (108045.9, 108595.1, 10092.2),
    (109667.7, 107222.4, 10097.9),
    (108026.8, 105480.6, 10086.4),
    (112321.8, 104221.2, 10079.4),
    (122829.8, 93402.2, 10026.6),
    (126278.7, 96203.8, 10097.0),
    (110704.1, 102478.5, 10061.2),
    (110464.1, 105179.0, 10084.5),
)


def seed000_site_from_tx():
    """000 Table 5 as a :class:`core.docking.transform.Helmert` (``site_from_tx``)."""
    t = SEED000_TABLE5
    return Helmert.from_parameters(
        t["translation_mm"], t["angles_rad"], (t["scale"] - 1.0) * 1e6, convention="position_vector"
    )


def seed000_site_points() -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """The 11 check points of 000 Table 6: IDs, site coordinates (RTS, mm) and where they lie
    in the transmitter frame if Table 5 holds exactly (mm)."""
    site = np.array(SEED000_TABLE6_RTS)
    tx = seed000_site_from_tx().inverse().apply(site)
    return tuple(str(k) for k in range(1, len(site) + 1)), site, tx


def posture_on_point(point_tx: np.ndarray, posture: int) -> Pose:
    """A posture of the seed-000 array with its probe on ``point_tx``: 000 Table 3's rotation
    ``posture`` (0–3), turned about the transmitter's axis so that the array faces the
    transmitter as it did on the nest point."""
    nest = np.array(SEED000_TABLE4_AVERAGE)
    turn = np.arctan2(point_tx[1], point_tx[0]) - np.arctan2(nest[1], nest[0])
    base = seed000_postures()[posture].rotation
    return Pose(rot_z(turn) @ base, np.asarray(point_tx, dtype=float))


# ---------------------------------------------------------------------------- a real day
#: The demo's array calibration error, mm per axis (1σ): what a calibrated array's file is
#: off by on site (0.05–0.1 mm). One error, drawn once, shared by every posture.
DEMO_ARRAY_SIGMA_MM = 0.1
#: The total station's error on the demo's control points, mm per axis (1σ).
DEMO_TOTAL_STATION_SIGMA_MM = 1.0
_DEMO_SEED = 2020


def demo_array_error(receivers: int, sigma_mm: float = DEMO_ARRAY_SIGMA_MM) -> np.ndarray:
    """(N, 3) mm: how far the demo's real receivers sit from where the array file says —
    the calibration error a crew's array has. Seeded: the same array every demo."""
    rng = np.random.default_rng([_DEMO_SEED, 1])
    return rng.normal(scale=sigma_mm, size=(16, 3))[:receivers]


def demo_points_truth(sigma_mm: float = DEMO_TOTAL_STATION_SIGMA_MM) -> np.ndarray:
    """(11, 3) mm: where 000 Table 6's points really are in the transmitter frame of the
    demo. The control points' file holds the total station's coordinates, each off by its
    measuring error (``sigma_mm`` per axis): the demo's probe is put on the real points, so
    that docking meets the total station's error as on site."""
    _, site, _ = seed000_site_points()
    rng = np.random.default_rng([_DEMO_SEED, 2])
    # The file's coordinates are the true ones plus the total station's error.
    true_site = site - rng.normal(scale=sigma_mm, size=site.shape)
    return seed000_site_from_tx().inverse().apply(true_site)
