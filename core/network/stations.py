"""A station: one transmitter set up in the network frame, ``world_from_tx``.

``p_world = rotation @ p_tx + translation`` (mm). A station predicts the scan angles at which
its fans sweep world points and their derivatives with respect to the point, which is all
that intersection needs; calibration adds the derivatives with respect to the pose itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.instruments.transmitter import Transmitter

# ‖RᵀR − I‖ above which a given rotation is not accepted as one.
_ORTHONORMAL_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class Station:
    """A transmitter and its pose ``world_from_tx`` (rotation (3, 3), translation (3,) mm)."""

    transmitter: Transmitter
    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        if not isinstance(self.transmitter, Transmitter):
            raise InputError("A station needs a Transmitter as its first element.")
        R = np.array(self.rotation, dtype=float)
        t = np.array(self.translation, dtype=float).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise InputError(
                f"A station pose is a (3, 3) rotation and a 3-vector; got {R.shape} and "
                f"{np.shape(self.translation)}."
            )
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise InputError("A station pose contains NaN or infinity.")
        if np.linalg.norm(R.T @ R - np.eye(3)) > _ORTHONORMAL_TOL or np.linalg.det(R) < 0:
            raise InputError(
                "A station rotation is not a proper rotation matrix (RᵀR ≠ I or det < 0).",
                "Give world_from_tx as an orthonormal matrix, e.g. from "
                "scipy.spatial.transform.Rotation.",
            )
        R.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "rotation", R)
        object.__setattr__(self, "translation", t)

    @property
    def name(self) -> str:
        return self.transmitter.name

    def to_tx(self, points_world: np.ndarray) -> np.ndarray:
        """World points (M, 3) in this transmitter's frame: ``Rᵀ (p − t)``."""
        return (np.asarray(points_world, dtype=float) - self.translation) @ self.rotation

    def predict_angles(self, points_world: np.ndarray) -> np.ndarray:
        """Scan angles (M, 2) of world points; NaN where a fan never reaches the point."""
        return self.transmitter.predict_angles(self.to_tx(points_world), unreachable="nan")

    def angle_jacobian(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scan angles (M, 2) and ∂θ/∂p_world (M, 2, 3); NaN rows where unreachable."""
        theta, dtheta_dtx = self.transmitter.angle_jacobian(self.to_tx(points_world))
        return theta, dtheta_dtx @ self.rotation.T

    def planes(self, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World planes n·p + d = 0 of both fans at the given scan angles (M, 2):
        unit normals (M, 2, 3) and offsets (M, 2) — 001 eqs 19–20."""
        n_world = self.transmitter.normals_at(np.asarray(angles, dtype=float)) @ self.rotation.T
        return n_world, self.transmitter.offsets - n_world @ self.translation


def as_stations(stations) -> tuple[Station, ...]:
    """Accept :class:`Station` objects or ``(transmitter, rotation, translation)`` tuples."""
    if isinstance(stations, Station):
        stations = [stations]
    out = []
    for k, item in enumerate(stations):
        if isinstance(item, Station):
            out.append(item)
            continue
        try:
            tx, R, t = item
        except (TypeError, ValueError):
            raise InputError(
                f"Station {k + 1} must be (transmitter, rotation, translation); got {item!r}."
            ) from None
        out.append(Station(tx, R, t))
    if not out:
        raise InputError("No stations were given.", "Give at least two transmitters' poses.")
    return tuple(out)
