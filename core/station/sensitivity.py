"""How a solved posture responds to its errors: the pose's covariance from angle noise and
its gain on receiver-position errors, with the same linearization and weights as
:func:`core.station.resection.resect`. Points, the probe calibration and the advisor share it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import GeometryError, InputError
from core.geometry.rotations import skew
from core.instruments.array import ReceiverArray
from core.instruments.transmitter import Transmitter
from core.station.resection import ResectionResult


@dataclass(frozen=True)
class PoseSensitivity:
    cov_timing: np.ndarray  # (6, 6) pose covariance from angle noise
    array_gain: np.ndarray  # (6, 3N) pose error per receiver-position error


def pose_sensitivity(tx, array, R, T, angle_sigma, observed=None) -> PoseSensitivity | None:
    """How a posture's pose estimate responds to angle noise and to receiver-position errors
    (the same linearization and weights ``resect`` uses). ``angle_sigma`` is a scalar or
    (N, 2); ``observed`` (N, 2) says which angles were used (default: all the fans reach).
    None when fewer than 3 receivers are swept by both fans."""
    P = array.in_frame(R, T)
    theta, dtheta = tx.angle_jacobian(P)
    used = np.isfinite(theta) if observed is None else observed & np.isfinite(theta)
    if used.all(axis=1).sum() < 3:
        return None
    sigma = np.broadcast_to(np.asarray(angle_sigma, dtype=float), theta.shape)
    Rx = array.positions @ R.T
    J = np.concatenate([dtheta @ skew(-Rx), dtheta], axis=2)  # (N, 2, 6)
    J = (J / np.where(used, sigma, 1.0)[..., None])[used]
    normal = J.T @ J
    try:
        cov = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        return None
    # An error δx_k in receiver k's calibrated position moves its angles by (∂θ/∂P) R δx_k.
    N = len(array)
    G = np.zeros((N, 2, N, 3))
    G[np.arange(N), :, np.arange(N), :] = dtheta @ R
    G = (G / np.where(used, sigma, 1.0)[..., None, None])[used].reshape(-1, 3 * N)
    return PoseSensitivity(cov, cov @ J.T @ G)


def posture_array_gain(tx: Transmitter, array: ReceiverArray, result: ResectionResult):
    """(6, 3N): how a solved posture's pose moves per millimetre of receiver-position error,
    with the observations and sigmas that solve actually used."""
    observed = np.isfinite(result.residuals)
    sensitivity = pose_sensitivity(
        tx, array, result.rotation, result.translation, result.sigma, observed
    )
    if sensitivity is None:
        raise GeometryError("A posture has fewer than 3 receivers; its array error is undefined.")
    return sensitivity.array_gain


def modelled_array_sigma(tx, array, position_sigma) -> float:
    """The array calibration error (mm per coordinate) a posture combination models: the
    given ``position_sigma``, else the array's own; 0 without an array. The transmitter and
    the array come together (the error is propagated through the poses they solved)."""
    if (tx is None) != (array is None):
        raise InputError("Give both the transmitter and the array, or neither.")
    if array is None:
        return 0.0
    sigma_x = array.position_sigma if position_sigma is None else float(position_sigma)
    if not (np.isfinite(sigma_x) and sigma_x >= 0):
        raise InputError("position_sigma must be a finite, non-negative length in mm.")
    return float(sigma_x)
