"""The receiver array: receivers at known positions in the ``array`` frame, probe at its origin.

000 Table 2 defines the frame: origin at the probe tip; z along the line from P0 through the
probe (Table 2 lists P0 at z = −943.99, so P0 lies on −z and z points from P0 towards the
probe); x perpendicular to z through P1 (P1 has y = 0 and x > 0); y by the right-hand rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.errors import GeometryError, InputError

# Relative flatness below which the receivers count as lying on one line / in one plane.
_COLLINEAR_RATIO = 1e-6
COPLANAR_RATIO = 1e-3
_MIN_SEPARATION_MM = 1.0


def geometry_ratios(points: np.ndarray) -> tuple[float, float]:
    """Singular-value ratios (s2/s1, s3/s1) of centred points: 0 means collinear / coplanar."""
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] == 0.0:
        return 0.0, 0.0
    return float(s[1] / s[0]), float(s[2] / s[0])


def table2_frame(
    points: np.ndarray, probe: np.ndarray, z_from: int = 0, x_through: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid transform ``array_from_measured`` of 000 Table 2: ``x = R @ p + t``.

    ``points`` (N, 3) and ``probe`` (3,) are in any measuring frame. The origin goes to the
    probe, z points from receiver ``z_from`` (P0) through the probe, x is perpendicular to z
    through receiver ``x_through`` (P1).
    """
    points = np.asarray(points, dtype=float)
    probe = np.asarray(probe, dtype=float)
    z = probe - points[z_from]
    if np.linalg.norm(z) < _MIN_SEPARATION_MM:
        raise GeometryError("P0 coincides with the probe tip, so the z axis is undefined.")
    z /= np.linalg.norm(z)
    v = points[x_through] - probe
    x = v - (v @ z) * z
    if np.linalg.norm(x) < _MIN_SEPARATION_MM:
        raise GeometryError(
            "P1 lies on the line through P0 and the probe, so the x axis is undefined.",
            "Choose another receiver to define the x axis.",
        )
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.array([x, y, z])
    return R, -R @ probe


@dataclass(frozen=True, eq=False)
class ReceiverArray:
    """Receiver positions (N, 3) in mm in the array frame, probe tip at the origin.

    ``position_sigma`` is the standard uncertainty (mm, per coordinate) of the calibrated
    positions; 000 §4.2.1 finds it dominates the error budget in practice.
    ``warnings`` lists geometry that is usable but weak (e.g. coplanar receivers).
    """

    positions: np.ndarray
    names: tuple[str, ...] = ()
    position_sigma: float = 0.0
    warnings: tuple[str, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        p = np.array(self.positions, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"Receiver positions must have shape (N, 3); got {p.shape}.")
        if not np.all(np.isfinite(p)):
            raise InputError("Receiver positions contain NaN or infinity.")
        n = len(p)
        if n < 3:
            raise InputError(
                f"A receiver array needs at least 3 receivers; this one has {n}.",
                "Add receivers to the array definition.",
            )
        names = tuple(self.names) if self.names else tuple(f"P{k}" for k in range(n))
        if len(names) != n:
            raise InputError(f"{len(names)} names were given for {n} receivers.")
        if len(set(names)) != n:
            raise InputError("Receiver names must be unique.")
        gaps = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(n) * 1e9
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        if gaps[i, j] < _MIN_SEPARATION_MM:
            raise GeometryError(
                f"Receivers {names[i]} and {names[j]} are {gaps[i, j]:.3f} mm apart; two "
                "receivers cannot share one position.",
                "Check the array geometry for a duplicated row.",
            )
        collinear, coplanar = geometry_ratios(p)
        if collinear < _COLLINEAR_RATIO:
            raise GeometryError(
                "The receivers lie on one line, so the array's rotation about that line "
                "cannot be determined.",
                "Use an array with receivers spread in at least two directions.",
            )
        warnings = []
        if coplanar < COPLANAR_RATIO:
            warnings.append(
                "The receivers lie in one plane: resection still works, but the linear "
                "initial estimate of 000 eqs 14–20 cannot be used and the pose is weaker."
            )
        if self.position_sigma < 0 or not np.isfinite(self.position_sigma):
            raise InputError("position_sigma must be a finite, non-negative length in mm.")
        p.flags.writeable = False
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "warnings", tuple(warnings))
        object.__setattr__(self, "_ratios", (collinear, coplanar))

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def is_coplanar(self) -> bool:
        return self._ratios[1] < COPLANAR_RATIO

    def geometry_ratios(self, mask=None) -> tuple[float, float]:
        """:func:`geometry_ratios` of all receivers (cached) or of those in ``mask``."""
        if mask is None or np.count_nonzero(mask) == len(mask):
            return self._ratios
        return geometry_ratios(self.positions[mask])

    @classmethod
    def from_measured(
        cls,
        points,
        probe,
        names=(),
        *,
        z_from: int = 0,
        x_through: int = 1,
        position_sigma: float = 0.0,
    ) -> ReceiverArray:
        """Build the array from receiver and probe positions measured in any frame,
        re-expressed in the 000 Table 2 frame (see :func:`table2_frame`)."""
        points = np.asarray(points, dtype=float)
        R, t = table2_frame(points, probe, z_from, x_through)
        return cls(points @ R.T + t, tuple(names), position_sigma)

    def in_table2_frame(self, z_from: int = 0, x_through: int = 1) -> ReceiverArray:
        """The same array with its axes re-defined as in 000 Table 2 (probe stays at 0)."""
        return ReceiverArray.from_measured(
            self.positions,
            np.zeros(3),
            self.names,
            z_from=z_from,
            x_through=x_through,
            position_sigma=self.position_sigma,
        )

    def in_frame(self, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
        """Receiver positions (N, 3) in another frame: ``R @ x + T`` (e.g. ``tx_from_array``)."""
        return self.positions @ np.asarray(rotation).T + np.asarray(translation)

    def subset(self, mask) -> ReceiverArray:
        mask = np.asarray(mask, dtype=bool)
        return ReceiverArray(
            self.positions[mask],
            tuple(n for n, m in zip(self.names, mask, strict=True) if m),
            self.position_sigma,
        )
