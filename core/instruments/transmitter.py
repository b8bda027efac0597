"""The rotary-laser transmitter: two fan planes turning about the Z axis.

Frame ``tx`` (000 §2.2, 001 §II.B): Z is the rotation axis; the origin is where plane 1 meets
Z; X lies in plane 1 at the strobe. Lengths in mm, angles in radians.

Model. Plane j (j = 1, 2) has unit normal ``n_j`` and offset ``d_j`` at the strobe (scan angle
θ = 0). At scan angle θ its normal is ``Rz(s θ) n_j`` with the same offset, where ``s = +1``
when the head turns counter-clockwise seen from +Z (000, 001) and ``s = -1`` when it turns
clockwise (003, whose eq 4 rotates normals by −a). A point P is swept by plane j at θ where

    f_j(θ) = (Rz(sθ) n_j)·P + d_j = A cos θ + s B sin θ + C = 0,
    A = aX + bY,  B = aY − bX,  C = cZ + d,           with n_j = (a, b, c).

That has two roots per revolution (or none: the point is beyond the fan's elevation limit).
A fan emits on one side of the axis only, a half-plane. **Sign convention of the normals:**
the fan of plane j points along the horizontal direction ``ẑ × n_j(θ)``, so the real root is
the one with ``(ẑ × n_j(θ))·P > 0`` — equivalently ``s·f_j'(θ) > 0``. 000's Table 1 normals
are already in this convention (fan 1 along +X at the strobe, fan 2 along −Y); 001's
normals (eqs 3–4) are the negatives of ours, which is why its mirror test (eq 11) reads
``(r × n1)·ẑ > 0``.

The three papers' parametrizations map onto this one model:

* normals + offsets (000 Table 1): :meth:`Transmitter.from_normals`;
* inclinations φ1, φ2, θoff, Δz (001 eqs 3–4, 17–18): :meth:`Transmitter.from_inclinations`;
* α0, α1, α2 (003 eqs 1–6): :meth:`Transmitter.from_alphas`.

Each has its inverse (``to_inclinations``, ``to_alphas``; the normals are the attributes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from core.errors import InputError, UnreachablePointError

TWO_PI = 2.0 * np.pi

# Tolerance for "this component is zero" when checking frame conventions of plane normals.
_FRAME_TOL = 1e-9


class Inclinations(NamedTuple):
    """001's internal parameters (eqs 3–4, 17–18): φ1, φ2, θoff in radians, Δz in mm."""

    phi1: float
    phi2: float
    theta_off: float
    delta_z: float


class Alphas(NamedTuple):
    """003's internal angles (eqs 1–6, Table 1) in radians.

    α0: azimuth separation of the fans; α1, α2: their inclinations as 003 defines them
    (fan 1 never reaches elevations above π − α1, fan 2 none above α2).
    """

    alpha0: float
    alpha1: float
    alpha2: float


def rot_z(angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about +Z by ``angle`` (...,) → (..., 3, 3)."""
    c = np.cos(angle)
    s = np.sin(angle)
    out = np.zeros((*np.shape(angle), 3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out


def scan_angle(t: np.ndarray, t0: np.ndarray, period: np.ndarray) -> np.ndarray:
    """Scan angle θ = 2π (t − t0) / T in [0, 2π), T the revolution period (000 eq 4).

    Times in any consistent unit (ticks or seconds). ``T`` is normally taken from
    consecutive strobes, ``T = t0' − t0``.
    """
    t = np.asarray(t, dtype=float)
    return np.mod(TWO_PI * (t - t0) / period, TWO_PI)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to (−π, π], for residuals between two scan angles."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), TWO_PI)


def inclination_planes(phi1, phi2, theta_off, delta_z) -> tuple[np.ndarray, np.ndarray]:
    """Canonical normals (..., 2, 3) and offsets (..., 2) from 001's φ1, φ2, θoff, Δz.

    001 eqs 3–4 and 17–18 with our sign convention, ``n = −n_001`` and ``d = −d_001``;
    vectorized over any broadcastable shapes of the four parameters (a whole PSO swarm).
    """
    phi1, phi2, theta_off, delta_z = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (phi1, phi2, theta_off, delta_z))
    )
    normals = np.empty((*phi1.shape, 2, 3))
    normals[..., 0, 0] = 0.0
    normals[..., 0, 1] = -np.cos(phi1)
    normals[..., 0, 2] = -np.sin(phi1)
    normals[..., 1, 0] = np.sin(theta_off) * np.cos(phi2)
    normals[..., 1, 1] = -np.cos(theta_off) * np.cos(phi2)
    normals[..., 1, 2] = -np.sin(phi2)
    offsets = np.zeros((*phi1.shape, 2))
    offsets[..., 1] = delta_z * np.sin(phi2)
    return normals, offsets


@dataclass(frozen=True, eq=False)
class Transmitter:
    """Internal parameters of one transmitter, in the canonical normal convention.

    Use the ``from_*`` constructors; the fields are read-only arrays.

    Attributes:
        normals: (2, 3) unit normals of planes 1 and 2 at the strobe.
        offsets: (2,) plane offsets d_j in mm (plane j: n_j·P + d_j = 0).
        rotation_sign: +1 when the head turns counter-clockwise seen from +Z, −1 otherwise.
        max_elevation: optional spec-sheet limit (rad) on |elevation| seen from the origin;
            points beyond it are treated as not swept even where the planes would reach.
        name: free text, e.g. the serial number.
    """

    normals: np.ndarray
    offsets: np.ndarray
    rotation_sign: int = 1
    max_elevation: float | None = None
    name: str = ""

    def __post_init__(self) -> None:
        n = np.array(self.normals, dtype=float).reshape(2, 3)
        d = np.array(self.offsets, dtype=float).reshape(2)
        if not (np.all(np.isfinite(n)) and np.all(np.isfinite(d))):
            raise InputError("Transmitter plane parameters contain NaN or infinity.")
        norms = np.linalg.norm(n, axis=1)
        if np.any(norms < 1e-12):
            raise InputError("A plane normal of the transmitter is the zero vector.")
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise InputError(
                f"Plane normals must be unit vectors (lengths {norms[0]:.6f}, {norms[1]:.6f}).",
                "Normalize them, or enter the inclinations instead.",
            )
        n = n / norms[:, None]
        horizontal = np.hypot(n[:, 0], n[:, 1])
        if np.any(horizontal < 1e-9):
            raise InputError(
                "A fan plane is perpendicular to the rotation axis, so it never sweeps across "
                "a receiver.",
                "Check the transmitter's internal parameters.",
            )
        if abs(np.cross(n[0], n[1])).max() < 1e-9:
            raise InputError("The two fan planes are parallel; they cannot give a direction.")
        if self.rotation_sign not in (1, -1):
            raise InputError("rotation_sign must be +1 (counter-clockwise) or −1 (clockwise).")
        if self.max_elevation is not None and not 0.0 < self.max_elevation <= np.pi / 2:
            raise InputError("max_elevation must lie in (0, π/2] radians.")
        n.flags.writeable = False
        d.flags.writeable = False
        object.__setattr__(self, "normals", n)
        object.__setattr__(self, "offsets", d)
        # Per-plane constants of the hot path (normals_at, _sweep), (2,) each: the normals'
        # components, and the squared length h² and azimuth of their horizontal parts.
        object.__setattr__(self, "_abc", tuple(np.ascontiguousarray(n[:, i]) for i in range(3)))
        object.__setattr__(self, "_horizontal2", n[:, 0] ** 2 + n[:, 1] ** 2)
        object.__setattr__(self, "_azimuth", np.arctan2(n[:, 1], n[:, 0]))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_normals(
        cls,
        n1,
        n2,
        d1: float = 0.0,
        d2: float = 0.0,
        *,
        rotation_sign: int = 1,
        fan_directions=None,
        max_elevation: float | None = None,
        name: str = "",
    ) -> Transmitter:
        """Planes from unit normals and offsets (000 Table 1, eq 1), lengths in mm.

        The normals are taken in the canonical convention (fan j along ``ẑ × n_j``), as in
        000's Table 1. If your normals follow another sign convention, give
        ``fan_directions`` — for each plane a horizontal vector pointing where its fan emits
        at the strobe — and each normal (with its offset) is flipped to match.
        """
        n = np.array([n1, n2], dtype=float)
        d = np.array([d1, d2], dtype=float)
        if n.shape != (2, 3):
            raise InputError("Plane normals must be two 3-vectors.")
        if fan_directions is not None:
            fans = np.asarray(fan_directions, dtype=float).reshape(2, 3)
            for j in range(2):
                side = np.cross([0.0, 0.0, 1.0], n[j]) @ fans[j]
                if abs(side) < 1e-12:
                    raise InputError(
                        f"fan direction {j + 1} is parallel to plane {j + 1}'s normal."
                    )
                if side < 0:
                    n[j] = -n[j]
                    d[j] = -d[j]
        return cls(n, d, rotation_sign, max_elevation, name)

    @classmethod
    def from_inclinations(
        cls,
        phi1: float,
        phi2: float,
        theta_off: float,
        delta_z: float = 0.0,
        *,
        rotation_sign: int = 1,
        max_elevation: float | None = None,
        name: str = "",
    ) -> Transmitter:
        """001's parametrization (eqs 3–4, 17–18): φ1, φ2, θoff in rad, Δz in mm.

        001's normals are the negatives of the canonical ones (see the module docstring), so
        ``n = −n_001`` and ``d = −d_001 = Δz sin φ2``. Plane 2 meets the Z axis at z = Δz.
        """
        normals, offsets = inclination_planes(phi1, phi2, theta_off, delta_z)
        return cls(normals, offsets, rotation_sign, max_elevation, name)

    @classmethod
    def from_alphas(
        cls,
        alpha0: float,
        alpha1: float,
        alpha2: float,
        *,
        rotation_sign: int = -1,
        max_elevation: float | None = None,
        name: str = "",
    ) -> Transmitter:
        """003's parametrization (eqs 1–6): α0, α1, α2 in rad; planes through the origin.

        003 rotates the normals with ``[[cos a, sin a], [−sin a, cos a]]`` (eq 4), i.e. by −a:
        its head turns clockwise seen from +Z, hence ``rotation_sign=-1`` by default. Fan 1 is
        along +X at the strobe and fan 2 reaches +X at θ = α0 (eq 5).
        """
        s = rotation_sign
        n1 = np.array([0.0, -np.sin(alpha1), np.cos(alpha1)])
        n2_aligned = np.array([0.0, -np.sin(alpha2), np.cos(alpha2)])
        # Fan 2 is aligned with +X at θ = α0, so at the strobe it stands α0 behind that,
        # counted against the head's sense of rotation: Rz(s α0) n2(0) = n2_aligned.
        n2 = rot_z(-s * alpha0) @ n2_aligned
        return cls(np.array([n1, n2]), np.zeros(2), rotation_sign, max_elevation, name)

    # ------------------------------------------------------------------ conversions
    def _require_canonical_plane1(self, what: str) -> None:
        n1 = self.normals[0]
        if abs(n1[0]) > _FRAME_TOL or abs(self.offsets[0]) > _FRAME_TOL or -n1[1] <= 0:
            raise InputError(
                f"These plane parameters cannot be written as {what}: plane 1 must contain the "
                "+X axis at the strobe and pass through the origin "
                f"(n1 = {np.array2string(n1, precision=6)}, d1 = {self.offsets[0]:.6g} mm).",
                "Use Transmitter.canonical() to re-express them in the standard frame first.",
            )

    def to_inclinations(self) -> Inclinations:
        """Inverse of :meth:`from_inclinations`. Requires plane 1 in the standard frame."""
        self._require_canonical_plane1("001 inclinations")
        (_, b1, c1), (a2, b2, c2) = self.normals
        phi1 = float(np.arctan2(-c1, -b1))
        phi2 = float(np.arctan2(-c2, np.hypot(a2, b2)))
        theta_off = float(np.arctan2(a2, -b2))
        sin_phi2 = np.sin(phi2)
        if abs(sin_phi2) < 1e-12:
            raise InputError("Plane 2 is parallel to the rotation axis, so Δz is undefined.")
        delta_z = float(self.offsets[1] / sin_phi2)
        return Inclinations(phi1, phi2, theta_off, delta_z)

    def to_alphas(self) -> Alphas:
        """Inverse of :meth:`from_alphas` (same ``rotation_sign``). Needs d1 = d2 = 0."""
        self._require_canonical_plane1("003 angles")
        if abs(self.offsets[1]) > _FRAME_TOL:
            raise InputError(
                "003's model has both planes through the origin, but "
                f"d2 = {self.offsets[1]:.6g} mm.",
                "Use the 001 inclinations (they carry Δz) or the plane normals instead.",
            )
        (_, b1, c1), (a2, b2, _) = self.normals
        alpha1 = float(np.arctan2(-b1, c1))
        fan2_azimuth = float(np.arctan2(a2, -b2))
        alpha0 = -self.rotation_sign * fan2_azimuth
        aligned = rot_z(-fan2_azimuth) @ self.normals[1]
        alpha2 = float(np.arctan2(-aligned[1], aligned[2]))
        return Alphas(alpha0, alpha1, alpha2)

    def canonical(self) -> tuple[Transmitter, np.ndarray, np.ndarray]:
        """Re-express the planes in the standard frame: plane 1 through the origin and +X.

        Returns ``(transmitter, R, t)`` with ``P_canonical = R @ P_this + t``. Scan angles are
        unchanged (the frame turns about the rotation axis and shifts along it).
        """
        n1 = self.normals[0]
        fan1_azimuth = np.arctan2(n1[0], -n1[1])  # azimuth of ẑ × n1 = (−b, a)
        z0 = -self.offsets[0] / n1[2]
        R = rot_z(-fan1_azimuth)
        normals = (R @ self.normals.T).T
        offsets = self.offsets + self.normals[:, 2] * z0
        normals[0, 0] = 0.0
        offsets[0] = 0.0
        t = -R @ np.array([0.0, 0.0, z0])
        tx = Transmitter(normals, offsets, self.rotation_sign, self.max_elevation, self.name)
        return tx, R, t

    def elevation_limits(self) -> np.ndarray:
        """Largest |elevation| (rad) each fan plane can reach, seen from its axis crossing.

        A half-plane inclined to the horizontal by ε sweeps elevations in (−ε, ε) only:
        ε_j = asin(√(a_j² + b_j²)). (003: fan 1 never above π − α1, fan 2 never above α2.)
        """
        return np.arcsin(np.clip(np.hypot(self.normals[:, 0], self.normals[:, 1]), 0.0, 1.0))

    # ------------------------------------------------------------------ forward model
    def normal_at(self, plane: int, theta: np.ndarray) -> np.ndarray:
        """Normal of plane ``plane`` (0 or 1) at scan angles ``theta`` (...,) → (..., 3)."""
        return rot_z(self.rotation_sign * np.asarray(theta, dtype=float)) @ self.normals[plane]

    def normals_at(self, angles: np.ndarray) -> np.ndarray:
        """Normals of both planes at their scan angles: (N, 2) → (N, 2, 3), n_j(θ_j)."""
        th = np.asarray(angles, dtype=float)
        cos_t = np.cos(th)
        sin_t = np.sin(th) if self.rotation_sign > 0 else -np.sin(th)
        a, b, c = self._abc
        out = np.empty((*th.shape, 3))
        out[..., 0] = a * cos_t - b * sin_t
        out[..., 1] = a * sin_t + b * cos_t
        out[..., 2] = c
        return out

    def _sweep(self, points: np.ndarray):
        """Where each plane sweeps each point: ``(theta, g, reachable, C, r2)``.

        Shapes (N, 2) but r2 (N, 1): θ is the emitting-side root, g = (ẑ × n_j(θ))·P the
        lever, C = cZ + d, and r2 = r² with r = |P_h| the distance of P from the axis.

        The horizontal part of n_j(θ) has length h = √(a² + b²) and azimuth α_j + sθ (α_j
        that of (a, b)), so f_j(θ) = h r cos(α_j + sθ − α_P) + C with α_P the azimuth of P:
        the plane reaches P when its normal is ψ = acos(−C / (h r)) to either side of α_P.
        The fan emits where (ẑ × n_j(θ))·P = h r sin(α_P − α_j − sθ) > 0, which is the root
        θ = s (α_P − α_j − ψ), with g = h r sin ψ = √(h²r² − C²) and ψ = atan2(g, −C). There
        is no real root when h²r² < C²: P is beyond the fan's elevation limit.
        """
        X = points[:, 0:1]
        Y = points[:, 1:2]
        r2 = X * X + Y * Y
        C = points[:, 2:3] * self._abc[2] + self.offsets
        g2 = self._horizontal2 * r2 - C * C
        reachable = (g2 >= 0.0) & (r2 > 0.0)
        g = np.sqrt(np.maximum(g2, 0.0))
        turn = np.arctan2(Y, X) - np.arctan2(g, -C) - self._azimuth
        theta = np.mod(turn if self.rotation_sign > 0 else -turn, TWO_PI)
        return theta, g, reachable, C, r2

    def predict_angles(
        self,
        points_tx,
        *,
        unreachable: Literal["raise", "nan"] = "raise",
    ) -> np.ndarray:
        """Scan angles (θ1, θ2) in [0, 2π) at which the fans sweep points in the tx frame.

        ``points_tx`` is (N, 3) (or (..., 3)) in mm; returns (N, 2) (or (..., 2)). A point
        that a fan never reaches (beyond its elevation limit, on the axis, or beyond
        ``max_elevation``) raises :class:`UnreachablePointError` naming it, or gives NaN with
        ``unreachable="nan"``.
        """
        P = np.asarray(points_tx, dtype=float)
        if P.shape[-1:] != (3,):
            raise InputError(f"Points must have shape (N, 3); got {P.shape}.")
        flat = P.reshape(-1, 3)
        if not np.all(np.isfinite(flat)):
            raise InputError("Point coordinates contain NaN or infinity.")
        theta, _, reachable, _, _ = self._sweep(flat)
        reachable &= self._within_spec(flat)[:, None]
        if not np.all(reachable):
            if unreachable == "raise":
                bad = int(np.flatnonzero(~reachable.all(axis=1))[0])
                p = flat[bad]
                elevation = np.degrees(np.arctan2(p[2], np.hypot(p[0], p[1])))
                limits = np.degrees(self.elevation_limits())
                raise UnreachablePointError(
                    f"Point {bad} at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm, elevation "
                    f"{elevation:.2f}°, is never swept by both fans (fan limits "
                    f"±{limits[0]:.2f}° and ±{limits[1]:.2f}°"
                    + (
                        f", spec limit ±{np.degrees(self.max_elevation):.2f}°"
                        if self.max_elevation
                        else ""
                    )
                    + ").",
                    "Move the target or the transmitter so the point is nearer the horizon.",
                )
            theta = np.where(reachable, theta, np.nan)
        return theta.reshape(*P.shape[:-1], 2)

    def _within_spec(self, points: np.ndarray) -> np.ndarray:
        if self.max_elevation is None:
            return np.ones(len(points), dtype=bool)
        elevation = np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1]))
        return np.abs(elevation) <= self.max_elevation

    def angle_jacobian(self, points_tx) -> tuple[np.ndarray, np.ndarray]:
        """Scan angles and their derivatives with respect to the point.

        Returns ``(theta, dtheta_dP)`` with shapes (N, 2) and (N, 2, 3):
        ∂θ_j/∂P = −s n_j(θ_j) / g_j with g_j = (ẑ × n_j(θ_j))·P > 0 (implicit function
        theorem on f_j(θ, P) = 0). Unreachable points give NaN rows. This is on the hot path
        of every solver.
        """
        P = np.asarray(points_tx, dtype=float).reshape(-1, 3)
        theta, g, reachable, C, r2 = self._sweep(P)
        if not reachable.all():
            theta = np.where(reachable, theta, np.nan)
            g = np.where(reachable, g, np.nan)
        # n_j(θ) from P itself, without cos θ and sin θ: its horizontal part has the component
        # −C/r along P_h (the plane contains P) and −g/r along ẑ × P_h (see _sweep).
        X = P[:, 0:1]
        Y = P[:, 1:2]
        k = -self.rotation_sign / g
        k_r2 = k / r2
        out = np.empty((len(P), 2, 3))
        out[..., 0] = (g * Y - C * X) * k_r2
        out[..., 1] = (g * X + C * Y) * -k_r2
        out[..., 2] = self._abc[2] * k
        return theta, out

    def fan_rows(self, plane, gradient_weights=None) -> FanRows:
        """The fans for a fixed list of rows, one plane each (``plane`` (M,) of 0 and 1): the
        model of one solve's observed angles, with the per-plane constants gathered once."""
        return FanRows(self, np.asarray(plane, dtype=np.intp), gradient_weights)

    def plane_residuals(self, points_tx, angles) -> np.ndarray:
        """Signed point-to-plane distances (mm) of points from the planes at the given angles.

        This is the quantity 000 minimises (eqs 9–10): e_j = n_j(θ_j)·P + d_j.
        """
        P = np.asarray(points_tx, dtype=float).reshape(-1, 3)
        n_theta = self.normals_at(np.asarray(angles, dtype=float).reshape(-1, 2))
        return np.einsum("nji,ni->nj", n_theta, P) + self.offsets

    # ------------------------------------------------------------------ internal parameters
    def inclination_plane_jacobian(self, points_tx, angles) -> np.ndarray:
        """Derivatives of the plane equations f_j = n_j(θ_j)·P + d_j with respect to 001's
        internal parameters q = (φ1, φ2, θoff, Δz), at given scan angles: (N, 2, 4).

        This is the Jacobian of 001's own residuals (eqs 22–23, 28) in the internal
        parameters. Plane 1 depends on φ1 only, plane 2 on φ2, θoff and Δz. Requires the
        standard frame (see :meth:`to_inclinations`).
        """
        phi1, phi2, theta_off, delta_z = self.to_inclinations()
        P = np.asarray(points_tx, dtype=float).reshape(-1, 3)
        th = np.asarray(angles, dtype=float).reshape(-1, 2)
        # Our normals are −n_001 (eqs 3–4) and d2 = Δz sin φ2; these are their derivatives
        # at the strobe, before the head's rotation Rz(sθ).
        s1, c1 = np.sin(phi1), np.cos(phi1)
        s2, c2 = np.sin(phi2), np.cos(phi2)
        so, co = np.sin(theta_off), np.cos(theta_off)
        dn1_dphi1 = np.array([0.0, s1, -c1])
        dn2_dphi2 = np.array([-so * s2, co * s2, -c2])
        dn2_dtheta_off = np.array([co * c2, so * c2, 0.0])

        def swept(v, theta):  # (Rz(sθ) v)·P for a fixed 3-vector v
            cos_t = np.cos(theta)
            sin_t = self.rotation_sign * np.sin(theta)
            x = v[0] * cos_t - v[1] * sin_t
            y = v[0] * sin_t + v[1] * cos_t
            return x * P[:, 0] + y * P[:, 1] + v[2] * P[:, 2]

        out = np.zeros((len(P), 2, 4))
        out[:, 0, 0] = swept(dn1_dphi1, th[:, 0])
        out[:, 1, 1] = swept(dn2_dphi2, th[:, 1]) + delta_z * c2
        out[:, 1, 2] = swept(dn2_dtheta_off, th[:, 1])
        out[:, 1, 3] = s2
        return out

    def inclination_jacobian(self, points_tx) -> tuple[np.ndarray, np.ndarray]:
        """Scan angles and their derivatives with respect to q = (φ1, φ2, θoff, Δz).

        Returns ``(theta, dtheta_dq)`` with shapes (N, 2) and (N, 2, 4). By the implicit
        function theorem on f_j(θ, q) = 0: ∂θ_j/∂q = −(∂f_j/∂q) / (∂f_j/∂θ), and
        ∂f_j/∂θ = s g_j with g_j = (ẑ × n_j(θ_j))·P (see :meth:`angle_jacobian`).
        Unreachable points give NaN rows.
        """
        P = np.asarray(points_tx, dtype=float).reshape(-1, 3)
        theta, g, reachable, _, _ = self._sweep(P)
        if not reachable.all():
            theta = np.where(reachable, theta, np.nan)
            g = np.where(reachable, g, np.nan)
        df_dq = self.inclination_plane_jacobian(P, theta)
        return theta, df_dq * (-self.rotation_sign / g)[..., None]

    # ------------------------------------------------------------------ inverse model
    def rays(self, angles) -> tuple[np.ndarray, np.ndarray]:
        """The line on which a receiver lies, from its scan angles (θ1, θ2).

        Returns ``(origins, directions)``, each (N, 3): the point of the line nearest the tx
        origin and the unit direction from there towards the receiver. The mirror solution —
        the "virtual receiver" on the non-emitting halves of the fans, 001 eqs 10–11 — is
        rejected by requiring the direction to lie on fan 1's emitting side (fan 2's where
        fan 1's test is ill-conditioned).
        """
        th = np.asarray(angles, dtype=float).reshape(-1, 2)
        n_theta = self.normals_at(th)
        n1, n2 = n_theta[:, 0], n_theta[:, 1]
        u = np.cross(n1, n2)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        ez = np.array([0.0, 0.0, 1.0])
        side1 = np.einsum("ni,ni->n", np.cross(ez, n1), u)
        side2 = np.einsum("ni,ni->n", np.cross(ez, n2), u)
        side = np.where(np.abs(side1) >= np.abs(side2), side1, side2)
        u *= np.where(side < 0, -1.0, 1.0)[:, None]
        # Nearest point to the origin on both planes: p = α n1 + β n2 with n_j·p = −d_j.
        G12 = np.einsum("ni,ni->n", n1, n2)
        det = 1.0 - G12**2
        d1, d2 = -self.offsets
        alpha = (d1 - G12 * d2) / det
        beta = (d2 - G12 * d1) / det
        origins = alpha[:, None] * n1 + beta[:, None] * n2
        return origins, u

    def directions(self, angles) -> np.ndarray:
        """Unit directions (N, 3) from the tx origin towards receivers, from (θ1, θ2).

        Exact when both planes pass through the origin (d = 0); otherwise the direction of
        the receiver's line, which differs from the true direction by about |d| / range.
        """
        return self.rays(angles)[1]

    def azimuth_elevation(self, angles) -> np.ndarray:
        """(azimuth, elevation) in rad, (N, 2): azimuth from +X towards +Y in (−π, π],
        elevation from the XY plane, positive towards +Z (001 eq 7)."""
        u = self.directions(angles)
        azimuth = np.arctan2(u[:, 1], u[:, 0])
        elevation = np.arctan2(u[:, 2], np.hypot(u[:, 0], u[:, 1]))
        return np.stack([azimuth, elevation], axis=1)

    def point_from_direction(self, azimuth, elevation, distance) -> np.ndarray:
        """Points (N, 3) at given azimuth, elevation (rad) and distance (mm) from the origin."""
        az = np.asarray(azimuth, dtype=float)
        el = np.asarray(elevation, dtype=float)
        r = np.asarray(distance, dtype=float)
        return np.stack(
            [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], axis=-1
        )

    def __repr__(self) -> str:
        n = np.array2string(self.normals, precision=6, separator=", ")
        return (
            f"Transmitter(normals={n}, offsets={self.offsets.tolist()}, "
            f"rotation_sign={self.rotation_sign}{', name=' + repr(self.name) if self.name else ''})"
        )


class FanRows:
    """Scan angles and their gradients for rows that each pair one point with one plane.

    The same model as :meth:`Transmitter.angle_jacobian`, on flat (M,) rows instead of
    (N, 2) pairs: a solver that keeps only the observed angles evaluates it several times
    per solve, and at a dozen rows the cost is the number of numpy calls, not the data.
    ``gradient_weights`` (M,) scale each row's gradient (e.g. −1/σ for weighted residuals).
    """

    def __init__(self, tx: Transmitter, plane: np.ndarray, gradient_weights=None):
        self._sign = tx.rotation_sign
        self._c = tx._abc[2][plane]
        self._d = tx.offsets[plane]
        self._h2 = tx._horizontal2[plane]
        self._azimuth = tx._azimuth[plane]
        weights = 1.0 if gradient_weights is None else np.asarray(gradient_weights, dtype=float)
        self._gradient_scale = -self._sign * weights

    def angles_with_gradient(self, points: np.ndarray, *, reduce: bool = True):
        """``(theta, gradient, reachable)`` for points (M, 3), row m swept by its plane.

        theta (M,) in [0, 2π) — or, with ``reduce=False``, the same angle up to a whole
        number of turns, for a caller that wraps differences anyway; gradient (M, 3) is
        ∂θ/∂P times the row's weight. Both are NaN where the point is beyond the fan's
        elevation limit, at it, or on the axis (``reachable`` False).
        """
        X, Y, C, r2, g, reachable = self._sweep(points)
        theta = self._theta(X, Y, C, g, reduce)
        # See angle_jacobian: ∂θ/∂P = −s n(θ)/g with n(θ) written from P itself. Unreachable
        # rows have g = NaN (never 0), so they give NaN without a warning.
        k = self._gradient_scale / g
        k_r2 = k / r2
        gradient = np.empty((len(g), 3))
        gradient[:, 0] = (g * Y - C * X) * k_r2
        gradient[:, 1] = (C * Y + g * X) * -k_r2
        gradient[:, 2] = self._c * k
        return theta, gradient, reachable

    def angles(self, points: np.ndarray, *, reduce: bool = True):
        """``(theta, reachable)`` as :meth:`angles_with_gradient` gives them, without the
        gradient (what a finite-difference solver evaluates)."""
        X, Y, C, _, g, reachable = self._sweep(points)
        return self._theta(X, Y, C, g, reduce), reachable

    def _sweep(self, points):
        X, Y, Z = points[:, 0], points[:, 1], points[:, 2]
        r2 = X * X + Y * Y
        C = self._c * Z + self._d
        g2 = self._h2 * r2 - C * C
        # g² > 0 implies r² > 0; at the fan's limit (g = 0) the gradient is infinite.
        reachable = g2 > 0.0
        g = np.sqrt(np.where(reachable, g2, np.nan))
        return X, Y, C, r2, g, reachable

    def _theta(self, X, Y, C, g, reduce):
        # θ = s (α_P − atan2(g, −C) − α_j), see Transmitter._sweep.
        if self._sign > 0:
            theta = np.arctan2(Y, X) - np.arctan2(g, -C) - self._azimuth
        else:
            theta = np.arctan2(g, -C) + self._azimuth - np.arctan2(Y, X)
        return np.mod(theta, TWO_PI) if reduce else theta
