"""Predicted point uncertainty: a probe by single-station resection, a receiver by a network.

Everything here is covariance propagation from the geometry alone (no simulated data), for
planning; the ``simulate_*`` functions run the real solvers on simulated data to confirm it.

**Angle noise** (:class:`AngleNoise`). One scan angle from one revolution has standard
deviation ``per_revolution``; a reading averages ``revolutions`` of them, as the capture
does, so its timing noise falls as 1/√N — down to ``floor``, the part that does not average
away (003 §6: little is gained beyond about 2 s; 003's internal angles and environmental
effects). The effective σ of a reading is √(σ²/N + floor²), white across receivers and fans.

**Single station with a receiver array** (:func:`predict_resection`). The pose
``tx_from_array = (R, T)`` is solved from the receivers' angles (``core.station.resection``); the
probe is T. Two contributions:

* angle noise: the resection's own covariance, (JᵀJ)⁻¹ of the weighted angle Jacobian
  (the Cramér–Rao bound, ``core.station.resection``'s pose model);
* array calibration (000 §4.2.1: it dominates in practice): the receivers' positions in the
  array frame are known only to σ_x. A position error δx moves the observed angles by
  G R δx (G = ∂θ/∂P), which the solver, holding the nominal positions, turns into a pose
  error N⁻¹ Jᵀ W G R δx. It is the *same* δx in every posture with that array, so the
  postures' errors are correlated and do not average out like the angle noise does.

With P postures (000's four) the probe is their mean (000 Table 4's average row):
Σ = (1/P²) Σ_i Σ_angles,i + Ā Σ_x Āᵀ with Ā the mean of the postures' sensitivities.

**Network** (:func:`predict_network`). Angle noise by ``core.network.predict_covariance``
(the ML intersection's Cramér–Rao bound), and optionally the stations' calibration
uncertainty: a station pose error e moves the predicted angles by D e and the point by
−H⁻¹ Jᵀ W D e, shared by every point the station sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.geometry.rotations import skew
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter, rot_z
from core.network import Station, intersect, predict_covariance
from core.network.stations import as_stations
from core.station.resection import DEFAULT_SIGMA, linearize_poses, resect_batch
from core.uncertainty.coverage import PROBABILITY, coordinate_expanded, radial_quantile

#: Revolutions a default capture averages: 2 s at 50 revolutions per second (003 §6).
DEFAULT_REVOLUTIONS = 100
# Smallest eigenvalue ratio of the column-equilibrated normal matrix of a posture for its
# pose to count as determined (its worst direction ~10⁶ times less certain than its best).
_POSE_SINGULAR_RATIO = 1e-12
_BLOCK_POINTS = 16384


@dataclass(frozen=True)
class AngleNoise:
    """Scan-angle noise of a reading averaged over revolutions (rad).

    The default is ``core.station.resection``'s a-priori σ for a 2 s capture (1e-5 rad) read as
    white noise of 1e-4 rad per revolution averaged over 100 revolutions.
    """

    per_revolution: float = DEFAULT_SIGMA * math.sqrt(DEFAULT_REVOLUTIONS)
    revolutions: int = DEFAULT_REVOLUTIONS
    floor: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.per_revolution) and self.per_revolution > 0):
            raise InputError(
                f"The angle noise per revolution must be a positive angle in rad; got "
                f"{self.per_revolution}.",
                "Use the scatter the capture reports for one revolution.",
            )
        if int(self.revolutions) != self.revolutions or self.revolutions < 1:
            raise InputError(
                f"revolutions must be a whole number of at least 1; got {self.revolutions}."
            )
        object.__setattr__(self, "revolutions", int(self.revolutions))
        if not (math.isfinite(self.floor) and self.floor >= 0):
            raise InputError(f"The angle noise floor must be ≥ 0 rad; got {self.floor}.")

    @classmethod
    def of_reading(cls, sigma: float) -> AngleNoise:
        """Noise given directly as the σ of an averaged reading (one 'revolution')."""
        return cls(per_revolution=sigma, revolutions=1)

    @property
    def sigma(self) -> float:
        """σ of one averaged reading: √(σ_rev²/N + floor²), rad."""
        return math.sqrt(self.per_revolution**2 / self.revolutions + self.floor**2)

    def describe(self) -> str:
        arcsec = 180 / math.pi * 3600
        text = (
            f"angle σ {self.per_revolution * arcsec:.2f}″ per revolution, "
            f"{self.revolutions} revolution(s) averaged"
        )
        if self.floor:
            text += f", floor {self.floor * arcsec:.2f}″"
        return text + f" → {self.sigma * arcsec:.3f}″ ({self.sigma:.2e} rad) per reading"


@dataclass(frozen=True, eq=False)
class PointPrediction:
    """Predicted uncertainty of points (probes or receivers).

    Attributes:
        points: (M, 3) the points, mm, in ``frame``.
        covariance: (M, 3, 3) total covariance, mm² (NaN where not determined).
        components: name → (M, 3, 3): the parts that add up to ``covariance``
            ("angle noise", and "array calibration" or "station calibration").
        determined: (M,) False where the set-up cannot fix the point (receivers out of the
            fans, fewer than 3 receivers, a point no two stations see).
        frame: "tx" or "world".
        assumptions: what the numbers rest on, in words.
    """

    points: np.ndarray
    covariance: np.ndarray
    components: dict
    determined: np.ndarray
    frame: str
    assumptions: str

    @property
    def std(self) -> np.ndarray:
        """(M, 3) standard uncertainties of the coordinates, mm."""
        return np.sqrt(np.einsum("mii->mi", self.covariance))

    def radius(self, probability: float = PROBABILITY) -> np.ndarray:
        """(M,) radius (mm) of the sphere that holds the true point with ``probability``."""
        return radial_quantile(self.covariance, probability)

    def expanded(self, probability: float = PROBABILITY) -> np.ndarray:
        """(M, 3) per-coordinate expanded uncertainties (k = 1.96 at 95 %), mm."""
        return coordinate_expanded(self.covariance, probability)

    def share(self, name: str) -> np.ndarray:
        """(M,) fraction of the total variance (trace) that component ``name`` makes up."""
        total = np.trace(self.covariance, axis1=1, axis2=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.trace(self.components[name], axis1=1, axis2=2) / total


# ---------------------------------------------------------------------------- helpers
def _points(points, what="Points") -> np.ndarray:
    try:
        P = np.array(points, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers (mm).") from None
    if P.ndim == 1 and P.size == 3:
        P = P[None]
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise InputError(f"{what} must be a finite (M, 3) array in mm; got shape {P.shape}.")
    return P


def _noise(noise) -> AngleNoise:
    if isinstance(noise, AngleNoise):
        return noise
    if isinstance(noise, int | float) and not isinstance(noise, bool):
        return AngleNoise.of_reading(float(noise))
    raise InputError("noise must be an AngleNoise or the σ of a reading in rad.")


def _single_station(station) -> tuple[Transmitter, np.ndarray, np.ndarray, str]:
    """(transmitter, R, t, frame) of ``world_from_tx``; identity for a bare transmitter."""
    if isinstance(station, Transmitter):
        return station, np.eye(3), np.zeros(3), "tx"
    if isinstance(station, Station):
        return station.transmitter, station.rotation, station.translation, "world"
    raise InputError("A single-station set-up needs a Transmitter or a Station.")


def facing_postures(points_tx, turns=(0.0,)) -> np.ndarray:
    """Array postures ``tx_from_array`` rotations (M, P, 3, 3) for probes at ``points_tx``:
    the array's z axis (from P0 towards the probe) pointing down the transmitter's axis, as
    a probe is held on a point, and its x axis horizontal towards the transmitter, then
    turned about the vertical by each of ``turns`` (rad)."""
    P = _points(points_tx)
    horizontal = -P[:, :2]
    length = np.linalg.norm(horizontal, axis=1, keepdims=True)
    x = np.zeros_like(P)
    x[:, :2] = np.where(length > 0, horizontal / np.where(length > 0, length, 1.0), [1.0, 0.0])
    z = np.broadcast_to([0.0, 0.0, -1.0], P.shape)
    y = np.cross(z, x)
    base = np.stack([x, y, z], axis=-1)  # columns: images of the array axes
    turn = rot_z(np.asarray(turns, dtype=float).ravel())  # (P, 3, 3)
    return np.einsum("pij,mjk->mpik", turn, base)


def _postures(postures, probes_tx, R_world) -> np.ndarray:
    """Rotations tx_from_array (M, P, 3, 3) from the accepted forms of ``postures``."""
    M = len(probes_tx)
    if postures is None:
        return facing_postures(probes_tx)
    if isinstance(postures, int) and not isinstance(postures, bool):
        if postures < 1:
            raise InputError(f"The number of postures must be at least 1; got {postures}.")
        return facing_postures(probes_tx, np.arange(postures) * 2 * np.pi / postures)
    Rp = np.array(postures, dtype=float)
    if Rp.shape == (3, 3):
        Rp = Rp[None]
    if Rp.ndim == 3 and Rp.shape[1:] == (3, 3):
        Rp = np.broadcast_to(Rp, (M, *Rp.shape))
    if Rp.ndim != 4 or Rp.shape[0] != M or Rp.shape[2:] != (3, 3):
        raise InputError(
            "postures must be None, a number of postures, rotations (P, 3, 3) shared by all "
            f"points or (M, P, 3, 3) per point; got shape {Rp.shape}."
        )
    orthonormal = np.einsum("mpji,mpjk->mpik", Rp, Rp) - np.eye(3)
    if np.abs(orthonormal).max() > 1e-6 or np.any(np.linalg.det(Rp) < 0):
        raise InputError("A posture is not a proper rotation matrix.")
    # Given in the frame of the points (world for a station): bring them into tx.
    return np.einsum("ji,mpjk->mpik", R_world, Rp)


def _array_covariance(array: ReceiverArray, array_sigma, array_covariance) -> np.ndarray:
    K = len(array)
    if array_covariance is not None:
        C = np.array(array_covariance, dtype=float)
        if C.shape != (3 * K, 3 * K) or not np.all(np.isfinite(C)):
            raise InputError(
                f"The array covariance must be a finite ({3 * K}, {3 * K}) matrix over the "
                f"receivers' x, y, z in mm²; got shape {C.shape}."
            )
        return C
    sigma = array.position_sigma if array_sigma is None else float(array_sigma)
    if not (math.isfinite(sigma) and sigma >= 0):
        raise InputError(f"The array calibration σ must be ≥ 0 mm; got {sigma}.")
    return sigma**2 * np.eye(3 * K)


# ---------------------------------------------------------------------------- resection
def predict_resection(
    station,
    array: ReceiverArray,
    probes,
    *,
    postures=None,
    noise=None,
    array_sigma: float | None = None,
    array_covariance=None,
) -> PointPrediction:
    """Predicted probe uncertainty of single-station resection at probe positions (M, 3).

    Args:
        station: a :class:`Transmitter` (probes in its tx frame) or a :class:`Station`
            (probes in the world frame; covariances returned in world).
        array: the receiver array (000 Table 2).
        postures: how the array is held — None (one posture, probe down, facing the
            transmitter: :func:`facing_postures`), a number P of postures turned evenly
            about the vertical, or rotations ``frame_from_array`` (P, 3, 3) or (M, P, 3, 3).
        noise: :class:`AngleNoise` or the σ (rad) of a reading; default :class:`AngleNoise`.
        array_sigma: σ (mm, per coordinate) of the calibrated receiver positions; default
            ``array.position_sigma``. ``array_covariance`` (3K, 3K) overrides it.
    """
    tx, R_world, t_world, frame = _single_station(station)
    if not isinstance(array, ReceiverArray):
        raise InputError("predict_resection needs a ReceiverArray.")
    noise = _noise(AngleNoise() if noise is None else noise)
    probes = _points(probes, "Probe positions")
    probes_tx = (probes - t_world) @ R_world
    rotations = _postures(postures, probes_tx, R_world)
    Sigma_x = _array_covariance(array, array_sigma, array_covariance)
    M, P = rotations.shape[:2]
    K = len(array)
    cov_angles = np.full((M, 3, 3), np.nan)
    cov_array = np.full((M, 3, 3), np.nan)
    determined = np.zeros(M, dtype=bool)
    for start in range(0, M, _BLOCK_POINTS):
        block = slice(start, min(M, start + _BLOCK_POINTS))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ca, cx, ok = _resection_block(
                tx, array, probes_tx[block], rotations[block], noise.sigma, Sigma_x
            )
        cov_angles[block], cov_array[block], determined[block] = ca, cx, ok
    # Back to the frame of the points.
    cov_angles = R_world @ cov_angles @ R_world.T
    cov_array = R_world @ cov_array @ R_world.T
    sigma_x = math.sqrt(np.trace(Sigma_x) / (3 * K)) if K else 0.0
    assumptions = (
        f"single-station resection, {K}-receiver array, {P} posture(s) averaged; "
        f"{noise.describe()}; array calibration σ {sigma_x:.3g} mm"
        + (" (full covariance given)" if array_covariance is not None else "")
    )
    return PointPrediction(
        probes,
        cov_angles + cov_array,
        {"angle noise": cov_angles, "array calibration": cov_array},
        determined,
        frame,
        assumptions,
    )


def _resection_block(tx, array, probes_tx, rotations, sigma, Sigma_x):
    M, P = rotations.shape[:2]
    K = len(array)
    E = M * P
    x = array.positions
    R = rotations.reshape(E, 3, 3)
    T = np.repeat(probes_tx, P, axis=0)
    receivers = np.einsum("eij,kj->eki", R, x) + T[:, None, :]
    theta = tx.predict_angles(receivers.reshape(-1, 3), unreachable="nan").reshape(E, K, 2)
    inv_sigma = np.full((E, K, 2), 1.0 / sigma)
    _, J, unusable = linearize_poses(tx, x, theta, inv_sigma, R, T)
    unusable |= ~np.isfinite(J).all(axis=-1)  # a receiver exactly at a fan's limit
    J[unusable] = 0.0
    both = (~unusable).all(axis=2).sum(axis=1) >= 3
    Jf = J.reshape(E, 2 * K, 6)
    N = np.einsum("emi,emj->eij", Jf, Jf)
    scale = np.sqrt(np.einsum("eii->ei", N))
    with np.errstate(divide="ignore", invalid="ignore"):
        equilibrated = N / (scale[:, :, None] * scale[:, None, :])
    equilibrated = np.where(both[:, None, None], equilibrated, np.eye(6))
    equilibrated = np.nan_to_num(equilibrated, nan=0.0)
    eig = np.linalg.eigvalsh(equilibrated)
    ok = both & (eig[:, 0] > _POSE_SINGULAR_RATIO * eig[:, -1])
    N_inv = np.full((E, 6, 6), np.nan)
    N_inv[ok] = np.linalg.inv(N[ok])
    # Sensitivity of the pose to the receivers' positions: N⁻¹ Jᵀ (∂r/∂x), where
    # ∂r/∂x_k = (∂r/∂P_k) R is the translation block of the weighted Jacobian times R.
    B = J[..., 3:] @ R[:, None]  # (E, K, 2, 3)
    A = np.einsum("eab,ekjb,ekjc->eakc", N_inv, J, B).reshape(E, 6, 3 * K)
    probe_angles = N_inv[:, 3:, 3:].reshape(M, P, 3, 3)
    A_mean = A[:, 3:].reshape(M, P, 3, 3 * K).mean(axis=1)
    cov_angles = probe_angles.sum(axis=1) / P**2
    cov_array = A_mean @ Sigma_x @ A_mean.transpose(0, 2, 1)
    ok_points = ok.reshape(M, P).all(axis=1)
    cov_angles[~ok_points] = np.nan
    cov_array[~ok_points] = np.nan
    return cov_angles, cov_array, ok_points


def simulate_resection(
    station,
    array: ReceiverArray,
    probe,
    *,
    postures=None,
    noise=None,
    array_sigma: float | None = None,
    trials: int = 2000,
    rng=0,
) -> np.ndarray:
    """Monte Carlo of :func:`predict_resection` at one probe: probe estimates (trials, 3).

    Each trial draws one calibration error of the array (σ_x per coordinate, shared by the
    postures) and fresh angle noise per posture, simulates the angles of the true
    receivers, solves every posture with the real solver (``core.station.resection.resect_batch``,
    vectorized over trials) holding the nominal array, and averages the postures' probes.
    """
    tx, R_world, t_world, _ = _single_station(station)
    noise = _noise(AngleNoise() if noise is None else noise)
    probe = _points(probe, "Probe position")
    if len(probe) != 1:
        raise InputError("simulate_resection takes one probe position.")
    probe_tx = (probe - t_world) @ R_world
    rotations = _postures(postures, probe_tx, R_world)[0]
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    sigma_x = array.position_sigma if array_sigma is None else float(array_sigma)
    x = array.positions
    x_true = x + sigma_x * gen.standard_normal((trials, *x.shape))
    estimates = np.zeros((trials, 3))
    for R in rotations:  # postures, not trials
        true = tx.predict_angles((x_true @ R.T + probe_tx).reshape(-1, 3), unreachable="nan")
        angles = true.reshape(trials, len(x), 2) + noise.sigma * gen.standard_normal(
            (trials, len(x), 2)
        )
        solved = resect_batch(
            tx, array, np.mod(angles, 2 * np.pi), noise.sigma, initial=(R, probe_tx[0])
        )
        estimates += solved.translations
    estimates /= len(rotations)
    return estimates @ R_world.T + t_world


# ---------------------------------------------------------------------------- network
def _station_covariances(station_covariances, S: int) -> np.ndarray:
    """A (6S, 6S) joint covariance of the station poses from (S, 6, 6) or (6S, 6S)."""
    C = np.array(station_covariances, dtype=float)
    if C.shape == (S, 6, 6):
        joint = np.zeros((6 * S, 6 * S))
        for s in range(S):
            joint[6 * s : 6 * s + 6, 6 * s : 6 * s + 6] = C[s]
        C = joint
    if C.shape != (6 * S, 6 * S) or not np.all(np.isfinite(C)):
        raise InputError(
            f"Station covariances must be (S, 6, 6) = ({S}, 6, 6) per station or one "
            f"({6 * S}, {6 * S}) joint matrix over (rotation [rad], translation [mm]) of each "
            f"station; got shape {np.shape(station_covariances)}.",
            "Pass NetworkCalibration.station_covariances.",
        )
    return C


def predict_network(
    stations,
    points,
    *,
    noise=None,
    station_covariances=None,
) -> PointPrediction:
    """Predicted uncertainty of receivers intersected by a network at world points (M, 3).

    Args:
        stations: :class:`Station` objects or (transmitter, rotation, translation).
        noise: :class:`AngleNoise` or the σ (rad) of a reading; default :class:`AngleNoise`.
        station_covariances: optional calibration uncertainty of the station poses —
            (S, 6, 6) per station (e.g. ``NetworkCalibration.station_covariances``) or a
            joint (6S, 6S) — ordered (rotation as a left perturbation in the world frame
            [rad], translation [mm]), as the calibration reports it.
    """
    stations = as_stations(stations)
    noise = _noise(AngleNoise() if noise is None else noise)
    P = _points(points)
    S, M = len(stations), len(P)
    # A point exactly at a fan's elevation limit has an infinite angle derivative there
    # (Transmitter.angle_jacobian divides by g = 0); it comes out undetermined, quietly.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        cov_angles = predict_covariance(stations, P, sigma=noise.sigma)
    determined = np.all(np.isfinite(cov_angles), axis=(1, 2))
    components = {"angle noise": cov_angles}
    total = cov_angles.copy()
    text = f"{S}-station network intersection (ML); {noise.describe()}"
    if station_covariances is not None:
        C = _station_covariances(station_covariances, S)
        cov_stations = np.full((M, 3, 3), np.nan)
        for start in range(0, M, _BLOCK_POINTS):
            block = slice(start, min(M, start + _BLOCK_POINTS))
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                cov_stations[block] = _station_block(
                    stations, P[block], cov_angles[block], noise.sigma, C
                )
        components["station calibration"] = cov_stations
        total = total + cov_stations
        text += "; station poses with their calibration covariance"
    return PointPrediction(P, total, components, determined, "world", text)


def _station_block(stations, P, H_inv, sigma, C):
    """Point covariance (n, 3, 3) from the stations' pose covariance C (6S, 6S).

    With Jw = ∂θ/∂p / σ and D_s = ∂θ/∂(δ_s, t_s) — δ a left rotation of world_from_tx,
    ∂θ/∂δ = (∂θ/∂p) [p − t]×, ∂θ/∂t = −∂θ/∂p — the point moves by
    −H⁻¹ Σ_s Jw_sᵀ D_s e_s / σ.
    """
    n, S = len(P), len(stations)
    A = np.zeros((n, 3, 6 * S))
    for s, station in enumerate(stations):
        seen = np.isfinite(station.predict_angles(P))
        _, G = station.angle_jacobian(P)  # ∂θ/∂p_world (n, 2, 3)
        G = np.where(seen[..., None], G, 0.0)
        D = np.concatenate([G @ skew(P - station.translation), -G], axis=-1)
        A[:, :, 6 * s : 6 * s + 6] = -np.einsum("nab,njb,njc->nac", H_inv, G, D) / sigma**2
    return A @ C @ A.transpose(0, 2, 1)


def simulate_network(
    stations,
    points,
    *,
    noise=None,
    station_covariances=None,
    trials: int = 1000,
    rng=0,
) -> np.ndarray:
    """Monte Carlo of :func:`predict_network`: intersected points (trials, M, 3).

    Each trial draws angle noise and, if given, one pose error of every station from its
    covariance; the angles are those the *true* (perturbed) stations would measure, the
    points are intersected with the nominal ones by the real solver (ML, vectorized over
    trials and points).
    """
    stations = as_stations(stations)
    noise = _noise(AngleNoise() if noise is None else noise)
    P = _points(points)
    S, M = len(stations), len(P)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if station_covariances is not None:
        C = _station_covariances(station_covariances, S)
        errors = gen.multivariate_normal(np.zeros(6 * S), C, size=trials, method="eigh")
    else:
        errors = np.zeros((trials, 6 * S))
    angles = np.empty((S, trials, M, 2))
    for s, station in enumerate(stations):
        e = errors[:, 6 * s : 6 * s + 6]
        # True pose: R' = exp([δ]×) R, t' = t + δt; p_tx = R'ᵀ (p − t').
        R_true = Rotation.from_rotvec(e[:, :3]).as_matrix() @ station.rotation
        local = np.einsum(
            "eji,emj->emi", R_true, P[None] - (station.translation + e[:, 3:])[:, None]
        )
        angles[s] = station.transmitter.predict_angles(
            local.reshape(-1, 3), unreachable="nan"
        ).reshape(trials, M, 2)
    angles += noise.sigma * gen.standard_normal(angles.shape)
    result = intersect(stations, np.mod(angles, 2 * np.pi), sigma=noise.sigma)
    return result.points
