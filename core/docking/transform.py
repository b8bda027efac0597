"""The 7-parameter Helmert (similarity) transform: representation, conventions, PROJ strings.

``target = translation + scale · rotation @ source`` — for docking, ``site_from_tx`` (000
§4.2.2, Tables 5–6). Lengths in mm, angles in rad; PROJ strings use PROJ's units (m, ″, ppm).
Its estimation from common points is :mod:`core.docking.estimate`.

Conventions (see ``docs/helmert.md``):

* ``rotation`` acts on column vectors of the *source* frame (the position-vector view). It is
  orthonormal for an exact transform; ``exact=False`` marks PROJ's small-angle (linearized)
  matrix, which is kept as such so that such a transform reproduces PROJ to the µm.
* Rotation angles in a stated convention, as PROJ and EPSG define them:
  position vector (EPSG 9606): ``R = Rx(rx) Ry(ry) Rz(rz)``; coordinate frame (EPSG 9607):
  the same angles with the opposite sign, ``R = (Rx(rx) Ry(ry) Rz(rz))ᵀ``. Small-angle forms
  are ``I + [ω]×`` and ``I − [ω]×``.
* Covariances over a transform are 7×7 over ``(ε, t, s)``: a left rotation perturbation
  ``R ← exp([ε]×) R`` in the target frame (rad), the translation (mm), the scale factor —
  the order of ``docs/conventions.md`` (rotation, translation), scale last.
  :meth:`Helmert.parameters` maps them onto the conventional (tX, tY, tZ, rX, rY, rZ, dS).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from core.docking import proj_strings
from core.errors import InputError
from core.geometry.rotations import project_to_rotation, skew
from core.units import ARCSEC

Convention = Literal["position_vector", "coordinate_frame"]
CONVENTIONS: tuple[str, ...] = proj_strings.CONVENTIONS

#: Radians per arc-second.
PPM = 1e-6

#: Names and units of :meth:`Helmert.parameters`, EPSG/PROJ order.
PARAMETER_NAMES = ("tX", "tY", "tZ", "rX", "rY", "rZ", "dS")
PARAMETER_UNITS = ("mm", "mm", "mm", "rad", "rad", "rad", "ppm")

_ORTHONORMAL_TOL = 1e-9
_SMALL_ANGLE_FORM_TOL = 1e-12


def _active(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def rotation_from_angles(angles, convention: Convention, *, exact: bool = True) -> np.ndarray:
    """Rotation matrix of angles (rx, ry, rz) in rad, in PROJ's sense of the convention.

    Position vector, exact: ``Rx(rx) Ry(ry) Rz(rz)`` (active rotations; equivalently the
    intrinsic X–Y–Z sequence). Coordinate frame: its transpose. ``exact=False`` gives the
    small-angle matrices ``I ± [ω]×``.
    """
    _check_convention(convention)
    a = np.asarray(angles, dtype=float).reshape(3)
    R = _active(0, a[0]) @ _active(1, a[1]) @ _active(2, a[2]) if exact else np.eye(3) + skew(a)
    return R if convention == "position_vector" else R.T


def angles_from_rotation(rotation, convention: Convention) -> np.ndarray:
    """Inverse of :func:`rotation_from_angles` (exact); ry in [−π/2, π/2]."""
    _check_convention(convention)
    R = np.asarray(rotation, dtype=float)
    pv = R if convention == "position_vector" else R.T
    # Read the angles off the matrix directly: R[0, 2] = sin ry, and atan2 of the other
    # entries keeps full precision for small angles (scipy's Euler routine does not).
    ry = np.arctan2(pv[0, 2], np.hypot(pv[0, 0], pv[0, 1]))
    rx = np.arctan2(-pv[1, 2], pv[2, 2])
    rz = np.arctan2(-pv[0, 1], pv[0, 0])
    if np.hypot(pv[0, 0], pv[0, 1]) < 1e-12:  # gimbal lock: only rx ± rz is defined
        rz = 0.0
        rx = np.arctan2(pv[2, 1], pv[1, 1])
    return np.array([rx, ry, rz])


def angle_rates(angles, convention: Convention) -> np.ndarray:
    """E (3, 3) with ``ε = E · d(rx, ry, rz)``: angle changes → left rotation perturbation.

    Position vector, ``R = Rx(a) Ry(b) Rz(c)``: the angular velocity in the target frame is
    ``ȧ x̂ + ḃ Rx(a) ŷ + ċ Rx(a) Ry(b) ẑ``. Coordinate frame is its transpose, so its rotation
    is ``Rz(−c) Ry(−b) Rx(−a)``. Singular at ry = ±90° (gimbal lock).
    """
    _check_convention(convention)
    a, b, c = np.asarray(angles, dtype=float).reshape(3)
    ex, ey, ez = np.eye(3)
    if convention == "position_vector":
        Rx = _active(0, a)
        return np.column_stack([ex, Rx @ ey, Rx @ _active(1, b) @ ez])
    Rz = _active(2, -c)
    return -np.column_stack([Rz @ _active(1, -b) @ ex, Rz @ ey, ez])


def _check_convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise InputError(
            f"Unknown rotation convention {convention!r}.",
            "Use 'position_vector' (EPSG 9606) or 'coordinate_frame' (EPSG 9607).",
        )


def _points(points) -> tuple[np.ndarray, bool]:
    P = np.asarray(points, dtype=float)
    single = P.ndim == 1
    P = P.reshape(1, 3) if single and P.shape == (3,) else P
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"Points must have shape (N, 3) or (3,); got {np.shape(points)}.")
    return P, single


@dataclass(frozen=True)
class HelmertParameters:
    """The seven parameters in a stated rotation convention, for reports and the GUI.

    ``values`` are (tX, tY, tZ [mm], rX, rY, rZ [rad], dS [ppm]); ``covariance`` (7, 7) is in
    the same units (None when the transform carries none).
    """

    values: np.ndarray
    covariance: np.ndarray | None
    convention: str
    names: tuple[str, ...] = PARAMETER_NAMES
    units: tuple[str, ...] = PARAMETER_UNITS

    @property
    def std(self) -> np.ndarray:
        if self.covariance is None:
            return np.full(7, np.nan)
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def correlation(self) -> np.ndarray | None:
        if self.covariance is None:
            return None
        s = self.std
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.covariance / np.outer(s, s)

    def in_proj_units(self) -> tuple[np.ndarray, np.ndarray]:
        """Values and standard deviations in PROJ's units: m, arc-seconds, ppm."""
        factor = np.array([1e-3] * 3 + [1.0 / ARCSEC] * 3 + [1.0])
        return self.values * factor, self.std * factor


@dataclass(frozen=True, eq=False)
class Helmert:
    """A similarity transform ``target = translation + scale · rotation @ source``.

    Attributes:
        rotation: (3, 3); orthonormal with det +1 when ``exact`` (the default).
        translation: (3,) in mm — where the source origin lands in the target frame.
        scale: the factor (1 + dS·1e-6).
        exact: False for PROJ's small-angle matrix (not orthonormal), kept as PROJ uses it.
        covariance: optional (7, 7) over (ε [rad], t [mm], scale), see the module docstring.
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0
    exact: bool = True
    covariance: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        R = np.array(self.rotation, dtype=float)
        t = np.array(self.translation, dtype=float).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise InputError(
                f"A Helmert transform needs a (3, 3) rotation and a (3,) translation; got "
                f"{R.shape} and {t.shape}."
            )
        scale = float(self.scale)
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and np.isfinite(scale)):
            raise InputError("Helmert parameters contain NaN or infinity.")
        if scale <= 0.0:
            raise InputError(f"The scale factor must be positive; got {scale}.")
        if np.linalg.det(R) <= 0.0:
            raise InputError("The rotation matrix is a reflection (det ≤ 0), not a rotation.")
        if self.exact and np.abs(R.T @ R - np.eye(3)).max() > _ORTHONORMAL_TOL:
            raise InputError(
                "The rotation matrix is not orthonormal.",
                "Pass exact=False for PROJ's small-angle matrix, or orthonormalize it.",
            )
        cov = None
        if self.covariance is not None:
            cov = np.array(self.covariance, dtype=float)
            if cov.shape != (7, 7) or not np.all(np.isfinite(cov)):
                raise InputError("A Helmert covariance must be a finite (7, 7) matrix.")
            cov = 0.5 * (cov + cov.T)
            cov.flags.writeable = False
        R.flags.writeable = False
        t.flags.writeable = False
        object.__setattr__(self, "rotation", R)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "scale", scale)
        object.__setattr__(self, "exact", bool(self.exact))
        object.__setattr__(self, "covariance", cov)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def identity(cls) -> Helmert:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_parameters(
        cls,
        translation_mm,
        angles_rad,
        scale_ppm: float = 0.0,
        *,
        convention: Convention,
        exact: bool = True,
    ) -> Helmert:
        """From (tX, tY, tZ) in mm, (rX, rY, rZ) in rad in ``convention`` and dS in ppm."""
        R = rotation_from_angles(angles_rad, convention, exact=exact)
        return cls(R, translation_mm, 1.0 + float(scale_ppm) * PPM, exact=exact)

    @classmethod
    def from_proj(cls, text: str) -> Helmert:
        """Read a PROJ helmert string (PROJ's units: m, ″, ppm; see
        :mod:`core.docking.proj_strings`).

        The result reproduces PROJ: without ``+exact`` the small-angle matrix is kept, and
        ``+inv`` of a small-angle string gives PROJ's reverse, which transposes that matrix.
        """
        p = proj_strings.parse_helmert(text)
        convention = p.convention or "position_vector"
        forward = cls.from_parameters(
            np.array(p.translation_m) * 1e3,
            np.array(p.rotation_arcsec) * ARCSEC,
            p.scale_ppm,
            convention=convention,
            exact=p.exact,
        )
        if not p.inverse:
            return forward
        if p.exact:
            return forward.inverse()
        # PROJ reverses a small-angle helmert by transposing its matrix: x = Rᵀ(y − t)/s.
        Rt = forward.rotation.T
        return cls(Rt, -Rt @ forward.translation / forward.scale, 1.0 / forward.scale, False)

    # ------------------------------------------------------------------ use
    def apply(self, points) -> np.ndarray:
        """Transform points (N, 3) or (3,) in mm from the source to the target frame."""
        P, single = _points(points)
        out = self.translation + self.scale * (P @ self.rotation.T)
        return out[0] if single else out

    def apply_inverse(self, points) -> np.ndarray:
        """Target → source, exactly (see :meth:`inverse`)."""
        return self.inverse().apply(points)

    def inverse(self) -> Helmert:
        """The exact inverse ``source = R⁻¹ (target − t) / s``, covariance propagated.

        For a small-angle transform R⁻¹ is the true matrix inverse, not Rᵀ: applying a
        transform and then its inverse returns the points to rounding.
        """
        R, t, s = self.rotation, self.translation, self.scale
        Ri = R.T if self.exact else np.linalg.inv(R)
        cov = None
        if self.covariance is not None:
            # ε' = −Rᵀε; t' = −Rᵀt/s gives dt' = −Rᵀ[t]×ε/s − Rᵀdt/s + Rᵀt ds/s²;
            # s' = 1/s gives ds' = −ds/s².
            G = np.zeros((7, 7))
            G[:3, :3] = -Ri
            G[3:6, :3] = -Ri @ skew(t) / s
            G[3:6, 3:6] = -Ri / s
            G[3:6, 6] = Ri @ t / s**2
            G[6, 6] = -1.0 / s**2
            cov = G @ self.covariance @ G.T
        return Helmert(Ri, -Ri @ t / s, 1.0 / s, self.exact, cov)

    def __matmul__(self, other: Helmert) -> Helmert:
        """Composition: ``(a @ b).apply(x) == a.apply(b.apply(x))``.

        Covariances of the two factors are propagated as independent.
        """
        if not isinstance(other, Helmert):
            return NotImplemented
        Ra, ta, sa = self.rotation, self.translation, self.scale
        Rb, tb, sb = other.rotation, other.translation, other.scale
        cov = None
        if self.covariance is not None or other.covariance is not None:
            cov = np.zeros((7, 7))
            if self.covariance is not None:
                Ga = np.eye(7)
                Ga[3:6, :3] = -sa * skew(Ra @ tb)
                Ga[3:6, 6] = Ra @ tb
                Ga[6, 6] = sb
                cov += Ga @ self.covariance @ Ga.T
            if other.covariance is not None:
                Gb = np.zeros((7, 7))
                Gb[:3, :3] = Ra
                Gb[3:6, 3:6] = sa * Ra
                Gb[6, 6] = sa
                cov += Gb @ other.covariance @ Gb.T
        R = Ra @ Rb
        exact = self.exact and other.exact
        if exact:
            R = project_to_rotation(R)  # keep rounding from accumulating over long chains
        return Helmert(R, ta + sa * Ra @ tb, sa * sb, exact, cov)

    def apply_with_covariance(self, points, point_covariance=None):
        """Transformed points and their (N, 3, 3) covariance in mm².

        Combines the transform's own covariance (if any) with ``point_covariance`` of the
        source points (None, (3, 3) or (N, 3, 3)), to first order.
        """
        P, single = _points(points)
        Y = self.apply(P)
        cov = np.zeros((len(P), 3, 3))
        if self.covariance is not None:
            RP = P @ self.rotation.T
            # dy = −s[R x]× ε + dt + R x ds.
            A = np.concatenate(
                [-self.scale * skew(RP), np.broadcast_to(np.eye(3), (len(P), 3, 3)), RP[..., None]],
                axis=2,
            )
            cov += A @ self.covariance @ A.transpose(0, 2, 1)
        if point_covariance is not None:
            C = np.broadcast_to(np.asarray(point_covariance, dtype=float), (len(P), 3, 3))
            M = self.scale * self.rotation
            cov += M @ C @ M.T
        return (Y[0], cov[0]) if single else (Y, cov)

    # ------------------------------------------------------------------ reporting
    @property
    def scale_ppm(self) -> float:
        """Scale difference dS in ppm: ``scale = 1 + dS·1e-6``."""
        return (self.scale - 1.0) / PPM

    @property
    def translation_m(self) -> np.ndarray:
        return self.translation * 1e-3

    @property
    def matrix(self) -> np.ndarray:
        """The 4×4 homogeneous matrix (mm)."""
        M = np.eye(4)
        M[:3, :3] = self.scale * self.rotation
        M[:3, 3] = self.translation
        return M

    @property
    def proper_rotation(self) -> np.ndarray:
        """The rotation itself; for a small-angle transform the nearest orthonormal matrix."""
        return self.rotation if self.exact else project_to_rotation(self.rotation)

    @property
    def quaternion(self) -> np.ndarray:
        """Unit quaternion (w, x, y, z), scalar first, w ≥ 0, of :attr:`proper_rotation`.

        Hamilton convention: it rotates source vectors as :attr:`rotation` does.
        """
        x, y, z, w = Rotation.from_matrix(self.proper_rotation).as_quat()
        q = np.array([w, x, y, z])
        return -q if w < 0 else q

    @property
    def rotation_vector(self) -> np.ndarray:
        """Axis × angle (rad) of :attr:`proper_rotation`."""
        return Rotation.from_matrix(self.proper_rotation).as_rotvec()

    @property
    def rotation_angle(self) -> float:
        return float(np.linalg.norm(self.rotation_vector))

    def angles(self, convention: Convention = "position_vector") -> np.ndarray:
        """Rotation angles (rx, ry, rz) in rad in ``convention`` (see the module docstring).

        For a small-angle transform these are the angles of its linearized matrix.
        """
        if self.exact:
            return angles_from_rotation(self.rotation, convention)
        return self._small_angles(convention)

    def _small_angles(self, convention: Convention) -> np.ndarray:
        _check_convention(convention)
        R = self.rotation if convention == "position_vector" else self.rotation.T
        off = R - np.eye(3)
        if np.abs(off + off.T).max() > _SMALL_ANGLE_FORM_TOL:
            raise InputError(
                "This transform is not of PROJ's small-angle form (it is e.g. the exact "
                "inverse of one), so it has no small-angle parameters.",
                "Use the forward transform, or an exact one.",
            )
        return np.array([off[2, 1], off[0, 2], off[1, 0]])

    def parameters(self, convention: Convention = "position_vector") -> HelmertParameters:
        """(tX, tY, tZ [mm], rX, rY, rZ [rad], dS [ppm]) with their covariance."""
        angles = self.angles(convention)
        values = np.concatenate([self.translation, angles, [self.scale_ppm]])
        cov = None
        if self.covariance is not None:
            G = np.zeros((7, 7))
            G[:3, 3:6] = np.eye(3)
            G[3:6, :3] = np.linalg.inv(angle_rates(angles, convention))
            G[6, 6] = 1.0 / PPM
            cov = G @ self.covariance @ G.T
        return HelmertParameters(values, cov, convention)

    def to_proj(
        self,
        convention: Convention = "position_vector",
        *,
        pipeline: bool = False,
    ) -> str:
        """This transform as a PROJ helmert string (m, ″, ppm), for PROJ, pyproj or QGIS.

        Exact transforms are written with ``+exact``; small-angle ones without it.
        ``pipeline=True`` wraps it as ``+proj=pipeline +step +proj=helmert …``.
        """
        angles = self.angles(convention)
        return proj_strings.format_helmert(
            self.translation_m,
            angles / ARCSEC,
            self.scale_ppm,
            convention,
            exact=self.exact,
            pipeline=pipeline,
        )

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.3f}" for v in self.translation)
        a = ", ".join(f"{v:.9f}" for v in self.angles()) if self.exact else "small-angle"
        return (
            f"{type(self).__name__}(t=[{t}] mm, angles(position_vector)=[{a}] rad, "
            f"dS={self.scale_ppm:.3f} ppm)"
        )
