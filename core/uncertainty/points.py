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

With P postures (000's four) the point is a linear combination p = Σ_i W_i p_i of the
postures' probes p_i (Σ_i W_i = I), and with S_i the angle part of posture i and A_i its
sensitivity to the array, Σ = Σ_i W_i S_i W_iᵀ + (Σ_i W_i A_i) Σ_x (Σ_i W_i A_i)ᵀ. Two
combinations (``combination=``):

* ``"weighted"`` (the default) — what the program computes for a measured point,
  ``core.station.postures.combine_postures``: generalized least squares over the postures
  with their *joint* covariance C = blockdiag(S_i) + A Σ_x Aᵀ (A the postures' A_i stacked).
  The array term is one error shared by every posture, so it correlates them and does not
  average down; the weights W = (Hᵀ C⁻¹ H)⁻¹ Hᵀ C⁻¹ (H the identities stacked) take that
  into account, and Σ = (Hᵀ C⁻¹ H)⁻¹. Postures turned against each other see the shared
  error differently, so this is below the plain average whenever the array term matters.
* ``"average"`` — the plain mean, W_i = I/P (000 Table 4's "Average" row, and what the
  papers' tables report): Σ = (1/P²) Σ_i S_i + Ā Σ_x Āᵀ with Ā the mean of the A_i.

**Network** (:func:`predict_network`). Angle noise by ``core.network.predict_covariance``
(the ML intersection's Cramér–Rao bound), and optionally the stations' calibration
uncertainty: a station pose error e moves the predicted angles by D e and the point by
−H⁻¹ Jᵀ W D e, shared by every point the station sees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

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
#: How the postures of one point are combined: as the program does (generalized least
#: squares over their joint covariance, ``core.station.postures.combine_postures``), or the
#: plain mean of 000 Table 4's "Average" row.
COMBINATIONS = ("weighted", "average")
Combination = Literal["weighted", "average"]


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

    @classmethod
    def of_timing(
        cls,
        jitter_s: float,
        rate_hz: float,
        seconds: float,
        *,
        tick_hz: float | None = None,
        floor: float = 0.0,
    ) -> AngleNoise:
        """Noise of a front end's timing: each pulse (the strobe and the fan crossing) is off
        by ``jitter_s`` (1σ) and rounded to ticks of a ``tick_hz`` clock (uniform, σ =
        1/(tick_hz √12)); the head turns at ``rate_hz``, and a reading averages the
        revolutions of ``seconds``. One revolution's angle θ = 2π rate (t − t0) then has
        σ = 2π rate √2 √(jitter² + tick²/12) (the timing of the crossing and of the strobe, as
        003 models them)."""
        for value, name in ((jitter_s, "jitter_s"), (rate_hz, "rate_hz"), (seconds, "seconds")):
            if not (math.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be a finite, non-negative number; got {value}.")
        if rate_hz <= 0 or seconds <= 0:
            raise InputError("The head's rate and the capture's duration must be positive.")
        quantum = 0.0 if not tick_hz else 1.0 / (float(tick_hz) * math.sqrt(12.0))
        per_pulse = math.hypot(jitter_s, quantum)
        per_revolution = 2 * math.pi * rate_hz * math.sqrt(2.0) * per_pulse
        revolutions = max(1, round(seconds * rate_hz))
        return cls(per_revolution=per_revolution, revolutions=revolutions, floor=floor)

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
    tip_covariance=None,
    combination: Combination = "weighted",
    weight_draws: int = 0,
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
        tip_covariance: (3, 3) mm², the uncertainty of the probe tip in the array frame when
            the array was re-expressed about a calibrated tip
            (``ProbeCalibration.offset_covariance``): one offset δ shared by every posture,
            seen as R_i δ — as ``combine_postures`` models it. Default: none.
        combination: how a point's postures are combined (see the module docstring):
            ``"weighted"`` as the program does it (default), or ``"average"``, the plain
            mean of 000 Table 4's "Average" row. The same for one posture.
        weight_draws: 0 (default) weights the readings by the exact σ of ``noise``. The
            program weights each reading by the standard error its capture estimates from
            the scatter of ``noise.revolutions`` revolutions, off by a relative
            ≈ 1/√(2(N − 1)) (7 % at 100). The weighted combination cancels much of the
            shared array error by playing the postures against each other, and that
            cancellation is sensitive to those weights: with ``weight_draws`` = D > 0 the
            covariance is averaged over D seeded draws of the estimated standard errors
            (each χ-distributed with N − 1 degrees of freedom) — what a capture gives on
            average (cost × D). No effect for readings given directly (one revolution).
    """
    combination = _combination(combination)
    tx, R_world, t_world, frame = _single_station(station)
    if not isinstance(array, ReceiverArray):
        raise InputError("predict_resection needs a ReceiverArray.")
    noise = _noise(AngleNoise() if noise is None else noise)
    probes = _points(probes, "Probe positions")
    probes_tx = (probes - t_world) @ R_world
    rotations = _postures(postures, probes_tx, R_world)
    Sigma_x = _array_covariance(array, array_sigma, array_covariance)
    tip = _tip_covariance(tip_covariance)
    draws = _weight_draws(weight_draws, noise)
    M, P = rotations.shape[:2]
    K = len(array)
    names = ["angle noise", "array calibration"] + (["probe tip"] if tip is not None else [])
    parts = {name: np.full((M, 3, 3), np.nan) for name in names}
    determined = np.zeros(M, dtype=bool)
    block_points = max(1, _BLOCK_POINTS // max(1, draws))
    for start in range(0, M, block_points):
        block = slice(start, min(M, start + block_points))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            covariances, ok = _resection_block(
                tx,
                array,
                probes_tx[block],
                rotations[block],
                noise,
                Sigma_x,
                tip,
                combination,
                draws,
            )
        for name, covariance in zip(names, covariances, strict=True):
            parts[name][block] = covariance
        determined[block] = ok
    # Back to the frame of the points.
    parts = {name: R_world @ c @ R_world.T for name, c in parts.items()}
    sigma_x = math.sqrt(np.trace(Sigma_x) / (3 * K)) if K else 0.0
    assumptions = (
        f"single-station resection, {K}-receiver array, {P} posture(s) "
        + _COMBINATION_WORDS[combination]
        + (
            f", readings weighted by the standard errors each capture estimates ({draws} draws)"
            if draws
            else ""
        )
        + f"; {noise.describe()}; array calibration σ {sigma_x:.3g} mm"
        + (" (full covariance given)" if array_covariance is not None else "")
        + (
            f"; probe tip σ {math.sqrt(np.trace(tip) / 3):.3g} mm (calibrated)"
            if tip is not None
            else ""
        )
    )
    return PointPrediction(probes, sum(parts.values()), parts, determined, frame, assumptions)


def _tip_covariance(tip_covariance) -> np.ndarray | None:
    if tip_covariance is None:
        return None
    tip = np.array(tip_covariance, dtype=float)
    if tip.shape != (3, 3) or not np.all(np.isfinite(tip)):
        raise InputError(
            "The probe tip's covariance must be a finite (3, 3) matrix in mm² (the probe "
            "calibration's offset covariance)."
        )
    return tip


def _weight_draws(weight_draws, noise: AngleNoise) -> int:
    if isinstance(weight_draws, bool) or int(weight_draws) != weight_draws or weight_draws < 0:
        raise InputError(f"weight_draws must be a whole number ≥ 0; got {weight_draws!r}.")
    # One revolution: the σ is given, not estimated from a scatter.
    return int(weight_draws) if noise.revolutions >= 2 else 0


def _posture_parts(tx, array, probes_tx, rotations, sigma):
    """Per posture of each point: the probe's covariance from the angles S (M, P, 3, 3),
    its sensitivity to the receivers' positions A (M, P, 3, 3K), and whether every
    posture of the point is determined (M,)."""
    M, P = rotations.shape[:2]
    K = len(array)
    E = M * P
    x = array.positions
    R = rotations.reshape(E, 3, 3)
    T = np.repeat(probes_tx, P, axis=0)
    receivers = np.einsum("eij,kj->eki", R, x) + T[:, None, :]
    theta = tx.predict_angles(receivers.reshape(-1, 3), unreachable="nan").reshape(E, K, 2)
    # sigma: one σ for every reading, or (E, K, 2) per posture, receiver and fan.
    inv_sigma = np.broadcast_to(1.0 / np.asarray(sigma, dtype=float), (E, K, 2)).copy()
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
    probe_array = A[:, 3:].reshape(M, P, 3, 3 * K)
    return probe_angles, probe_array, ok.reshape(M, P).all(axis=1)


def _resection_block(tx, array, probes_tx, rotations, noise, Sigma_x, tip, combination, draws):
    """The parts of the combined probe's covariance (angle noise, array calibration and,
    with ``tip``, probe tip), each (M, 3, 3), and which points are determined (M,)."""
    M, P = rotations.shape[:2]
    K = len(array)
    if not draws:
        return _combined_parts(
            tx, array, probes_tx, rotations, noise.sigma, Sigma_x, tip, combination
        )
    # The solver's weights: each reading's standard error as its capture estimates it from
    # the scatter of N revolutions, σ √(χ²(N − 1) / (N − 1)). Seeded: the same answer twice.
    gen = np.random.default_rng(_WEIGHT_SEED)
    N = noise.revolutions
    total, ok = None, np.ones(M, dtype=bool)
    for _ in range(draws):
        estimated = noise.sigma * np.sqrt(gen.chisquare(N - 1, (M * P, K, 2)) / (N - 1))
        parts, ok_draw = _combined_parts(
            tx, array, probes_tx, rotations, estimated, Sigma_x, tip, combination
        )
        total = parts if total is None else [t + p for t, p in zip(total, parts, strict=True)]
        ok &= ok_draw
    return [t / draws for t in total], ok


def _combined_parts(tx, array, probes_tx, rotations, sigma, Sigma_x, tip, combination):
    S, A, ok = _posture_parts(tx, array, probes_tx, rotations, sigma)
    M, P = rotations.shape[:2]
    T = None if tip is None else rotations.reshape(M, 3 * P, 3)  # R_i stacked: tip seen as R_i δ
    W = np.full((M, P, 3, 3), np.nan)
    W[ok] = _combination_weights(
        S[ok], A[ok], Sigma_x, combination, None if T is None else (T[ok], tip)
    )
    parts = [np.einsum("mpab,mpbc,mpdc->mad", W, S, W)]
    WA = np.einsum("mpab,mpbk->mak", W, A)
    parts.append(WA @ Sigma_x @ WA.transpose(0, 2, 1))
    if tip is not None:
        WT = np.einsum("mpab,mpbc->mac", W, rotations)
        parts.append(WT @ tip @ WT.transpose(0, 2, 1))
    for part in parts:
        part[~ok] = np.nan
    return parts, ok


_WEIGHT_SEED = 2009  # 003's year: any fixed seed; the draws only average a scatter
_COMBINATION_WORDS = {
    "weighted": "combined weighted by their joint covariance (as the program does)",
    "average": "averaged (plain mean, 000 Table 4's Average)",
}


def _combination(combination) -> str:
    if combination not in COMBINATIONS:
        raise InputError(
            f"Unknown combination of postures {combination!r}.",
            "Use 'weighted' (as the program combines a point's postures) or 'average' "
            "(the plain mean of 000 Table 4).",
        )
    return combination


def _combination_weights(S, A, Sigma_x, combination, tip=None) -> np.ndarray:
    """Weights W (M, P, 3, 3) of the postures' probes, p = Σ_i W_i p_i, Σ_i W_i = I.

    S (M, P, 3, 3): each posture's probe covariance from the angles (independent between
    postures); A (M, P, 3, 3K): its sensitivity to the receivers' positions, whose error
    (covariance Sigma_x) is one and the same in every posture; tip: optionally
    ((M, 3P, 3) the postures' rotations stacked, (3, 3) the tip's covariance), the tip's
    error, also shared, seen as R_i δ.
    """
    M, P = S.shape[:2]
    if combination == "average" or P == 1 or M == 0:
        return np.broadcast_to(np.eye(3) / P, (M, P, 3, 3)).copy()
    # Generalized least squares over the joint covariance of the postures, as
    # core.station.postures.combine_postures (block_least_squares) solves a point.
    A_stacked = A.reshape(M, 3 * P, -1)
    C = A_stacked @ Sigma_x @ A_stacked.transpose(0, 2, 1)
    if tip is not None:
        turns, tip_cov = tip
        C = C + turns @ tip_cov @ turns.transpose(0, 2, 1)
    for i in range(P):
        C[:, 3 * i : 3 * i + 3, 3 * i : 3 * i + 3] += S[:, i]
    H = np.broadcast_to(np.tile(np.eye(3), (P, 1)), (M, 3 * P, 3))
    CiH = np.linalg.solve(C, H)  # C⁻¹ H (M, 3P, 3); C is symmetric
    covariance = np.linalg.inv(np.einsum("mia,mib->mab", H, CiH))
    W = covariance @ CiH.transpose(0, 2, 1)  # (M, 3, 3P)
    return W.reshape(M, 3, P, 3).transpose(0, 2, 1, 3)


def combination_weights(
    station,
    array: ReceiverArray,
    probe,
    *,
    postures=None,
    noise=None,
    array_sigma: float | None = None,
    array_covariance=None,
    tip_covariance=None,
    combination: Combination = "weighted",
) -> np.ndarray:
    """The weights (P, 3, 3) the prediction gives one probe's postures (in the frame of
    the points), with the exact σ of ``noise``: the combined point is Σ_i W_i p_i. Plain
    mean: I/P each."""
    combination = _combination(combination)
    tx, R_world, t_world, _ = _single_station(station)
    noise = _noise(AngleNoise() if noise is None else noise)
    probe = _points(probe, "Probe position")
    if len(probe) != 1:
        raise InputError("combination_weights takes one probe position.")
    probe_tx = (probe - t_world) @ R_world
    rotations = _postures(postures, probe_tx, R_world)
    Sigma_x = _array_covariance(array, array_sigma, array_covariance)
    tip = _tip_covariance(tip_covariance)
    P = rotations.shape[1]
    if combination == "average" or P == 1:
        return np.broadcast_to(np.eye(3) / P, (P, 3, 3)).copy()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        S, A, ok = _posture_parts(tx, array, probe_tx, rotations, noise.sigma)
    if not ok[0]:
        raise InputError("The set-up does not determine this probe in every posture.")
    turns = None if tip is None else (rotations.reshape(1, 3 * P, 3), tip)
    W = _combination_weights(S, A, Sigma_x, combination, turns)[0]
    # Weights act on tx-frame probes; in the frame of the points: R W Rᵀ.
    return R_world @ W @ R_world.T


def simulate_resection(
    station,
    array: ReceiverArray,
    probe,
    *,
    postures=None,
    noise=None,
    array_sigma: float | None = None,
    combination: Combination = "weighted",
    trials: int = 2000,
    rng=0,
) -> np.ndarray:
    """Monte Carlo of :func:`predict_resection` at one probe: probe estimates (trials, 3).

    Each trial draws one calibration error of the array (σ_x per coordinate, shared by the
    postures) and fresh angle noise per posture, simulates the angles of the true
    receivers, solves every posture with the real solver (``core.station.resection.resect_batch``,
    vectorized over trials) holding the nominal array, and combines the postures' probes:
    their plain mean, or (``"weighted"``) with the generalized-least-squares weights of
    their joint covariance at the nominal set-up (:func:`combination_weights`) — the
    weights ``combine_postures`` computes from each trial's own solutions differ from them
    only to first order in the errors, a negligible amount at mm-level errors over metres.
    """
    combination = _combination(combination)
    weights = combination_weights(
        station,
        array,
        probe,
        postures=postures,
        noise=noise,
        array_sigma=array_sigma,
        combination=combination,
    )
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
    W_tx = R_world.T @ weights @ R_world  # the weights act on tx-frame probes
    estimates = np.zeros((trials, 3))
    for R, W in zip(rotations, W_tx, strict=True):  # postures, not trials
        true = tx.predict_angles((x_true @ R.T + probe_tx).reshape(-1, 3), unreachable="nan")
        angles = true.reshape(trials, len(x), 2) + noise.sigma * gen.standard_normal(
            (trials, len(x), 2)
        )
        solved = resect_batch(
            tx, array, np.mod(angles, 2 * np.pi), noise.sigma, initial=(R, probe_tx[0])
        )
        estimates += solved.translations @ W.T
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
