"""Docking: estimating the Helmert transform ``site_from_tx`` from common points (000 §4.2.2).

:func:`estimate` works on arrays, :func:`dock` on named point sets. A closed-form
similarity (Umeyama, :func:`core.geometry.rotations.fit_similarity`) starts a weighted least-squares
adjustment with the covariances of both point sets; the result (:class:`HelmertEstimate`) is
a :class:`Helmert` that also carries its covariance, the per-point residuals and tests
(Baarda's w, minimal detectable biases, IGG robust weights), the leave-one-out view and the
check-point table of 000 Table 6. The transform itself — conventions, PROJ strings — is
:mod:`core.docking.transform`; its names are re-exported here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import optimize, stats
from scipy.spatial.transform import Rotation

from core.docking import identities
from core.docking.consensus import Consensus, consensus, point_tolerance
from core.docking.control_points import ControlPointSet, match
from core.docking.transform import (
    ARCSEC,
    CONVENTIONS,
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    PPM,
    Convention,
    Helmert,
    HelmertParameters,
    angle_rates,
    angles_from_rotation,
    rotation_from_angles,
)
from core.errors import ConvergenceError, GeometryError, InputError, TooFewObservationsError
from core.geometry.rotations import fit_similarity, rodrigues_with_jacobian, skew
from core.instruments.array import geometry_ratios
from core.stats.diagnostics import SolveDiagnostics
from core.stats.robust import RobustWeights
from core.stats.snooping import (
    critical_value,
    equivalent_normal_deviate,
    noncentrality,
)

__all__ = [
    "ARCSEC",
    "CONVENTIONS",
    "DEFAULT_TARGET_SIGMA",
    "LOCKABLE",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "POINT_USES",
    "PPM",
    "CheckTable",
    "Convention",
    "Helmert",
    "HelmertEstimate",
    "HelmertParameters",
    "LeaveOneOut",
    "PointTable",
    "angle_rates",
    "angles_from_rotation",
    "check_table",
    "dock",
    "estimate",
    "rotation_from_angles",
]

#: How a common point takes part: it determines the transform ("docking"), is only
#: compared with it ("check", 000 Table 6), or is left out ("off").
POINT_USES = ("docking", "check", "off")

#: Parameters that can be locked (held at a given value) in :func:`estimate`: the
#: position-vector angles (rad; ``R = Rx(rx) Ry(ry) Rz(rz)``) and the translation (mm).
LOCKABLE = ("rx", "ry", "rz", "tx", "ty", "tz")

#: A-priori standard deviation (mm per coordinate) of target points when none is given:
#: what a total station achieves on a prism at site distances.
DEFAULT_TARGET_SIGMA = 1.0

# Spread ratios of accidental unit mix-ups (target / source), with what they mean.
_UNIT_MIXUPS = {
    1000.0: "metres against millimetres",
    100.0: "metres against centimetres",
    10.0: "centimetres against millimetres",
    304.8: "feet against millimetres",
    1.0 / 0.3048: "feet against metres",
}


@dataclass(frozen=True, eq=False)
class CheckTable:
    """Check-point comparison in the layout of 000 Table 6.

    ``differences`` are reference − transformed (Table 6's DX, DY, DZ = RTS − RASS) in mm,
    ``lengths`` their norms (ΔL). ``mean``, ``rms`` and ``max_abs`` are over the check points
    for (DX, DY, DZ, ΔL); ``mean`` is signed, ``max_abs`` keeps the sign of the largest
    magnitude. ``expected_covariance`` (n, 3, 3) is the predicted covariance of each
    difference (from both point sets and the transform) when known, ``expected_std`` (n, 3)
    its diagonal's square root (files before issue 17's check rule keep only that).
    """

    ids: tuple[str, ...]
    reference: np.ndarray
    transformed: np.ndarray
    differences: np.ndarray
    lengths: np.ndarray
    mean: np.ndarray
    rms: np.ndarray
    max_abs: np.ndarray
    expected_std: np.ndarray | None = None
    expected_covariance: np.ndarray | None = None

    COLUMNS = ("DX", "DY", "DZ", "ΔL")

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def table(self) -> np.ndarray:
        """(n, 4) rows of DX, DY, DZ, ΔL in mm, in the order of :attr:`ids`."""
        return np.column_stack([self.differences, self.lengths])

    @property
    def summary(self) -> dict[str, np.ndarray]:
        """{"mean", "rms", "max"} → (4,) over DX, DY, DZ, ΔL."""
        return {"mean": self.mean, "rms": self.rms, "max": self.max_abs}


def check_table(ids, reference, transformed, expected_covariance=None) -> CheckTable:
    """Compare reference coordinates with transformed ones (000 Table 6).

    Args:
        ids: point names (n,).
        reference: (n, 3) coordinates of the reference (the total station, RTS) in mm.
        transformed: (n, 3) the other system's points after transformation (RASS), mm.
        expected_covariance: optional (n, 3, 3) predicted covariance of each difference.
    """
    ids = tuple(str(i) for i in ids)
    ref = np.asarray(reference, dtype=float).reshape(-1, 3)
    tra = np.asarray(transformed, dtype=float).reshape(-1, 3)
    if len(ref) != len(tra) or len(ids) != len(ref):
        raise InputError(
            f"A check table needs as many reference as transformed points and names; got "
            f"{len(ref)}, {len(tra)} and {len(ids)}."
        )
    d = ref - tra
    lengths = np.linalg.norm(d, axis=1)
    table = np.column_stack([d, lengths])
    if len(table):
        mean = table.mean(axis=0)
        rms = np.sqrt((table**2).mean(axis=0))
        max_abs = table[np.argmax(np.abs(table), axis=0), np.arange(4)]
    else:
        mean = rms = max_abs = np.full(4, np.nan)
    expected = cov = None
    if expected_covariance is not None:
        cov = np.asarray(expected_covariance, dtype=float).reshape(-1, 3, 3).copy()
        expected = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    return CheckTable(ids, ref, tra, d, lengths, mean, rms, max_abs, expected, cov)


@dataclass(frozen=True, eq=False)
class PointTable:
    """Per-point results of a docking, all arrays in the order of :attr:`ids`.

    Attributes:
        use: "docking", "check" or "off" per point, as requested.
        source, target: the coordinates given (mm); transformed: the source transformed.
        residuals: (N, 3) target − transformed in mm (for check points the discrepancy).
        residual_std: (N, 3) its a-priori standard deviation (mm): from the residual
            cofactor for docking points, from the prediction for the others.
        w: (N, 3) Baarda's w-statistic per coordinate: for docking points from the residual
            cofactor, for check, off and rejected points from the prediction (the test of a
            bias in that coordinate, correlations included). Standard normal without gross
            errors; NaN where a coordinate has no redundancy to test.
        redundancy: (N,) the point's share of the redundancy, tr(R_ii) ∈ [0, 3] (docking).
        mdb: (N, 3) minimal detectable bias per coordinate in mm (docking points).
        weights: (N,) final weight factors (1 for least squares; IGG weights when robust;
            0 for check and off points).
    """

    ids: tuple[str, ...]
    use: tuple[str, ...]
    source: np.ndarray
    target: np.ndarray
    transformed: np.ndarray
    residuals: np.ndarray
    residual_std: np.ndarray
    w: np.ndarray
    redundancy: np.ndarray
    mdb: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def lengths(self) -> np.ndarray:
        return np.linalg.norm(self.residuals, axis=1)

    @property
    def w_max(self) -> np.ndarray:
        """(N,) largest |w| of each point (NaN where nothing could be tested)."""
        w = np.abs(self.w)
        out = np.full(len(w), np.nan)
        has = np.isfinite(w).any(axis=1)
        out[has] = np.nanmax(w[has], axis=1)
        return out

    def index(self, point_id: str) -> int:
        try:
            return self.ids.index(str(point_id))
        except ValueError:
            raise InputError(f"No point named {point_id!r} in this docking.") from None


@dataclass(frozen=True, eq=False)
class LeaveOneOut:
    """How the transform moves when each docking point is left out in turn.

    Rows follow :attr:`ids` (the docking points that took part; after a robust estimate
    the rejected ones are left out, since they do not move the transform).
    ``delta_rotation`` is the rotation of the reduced solution relative to the full one
    (rotation vector in the target frame, rad),
    ``delta_translation`` in mm, ``delta_scale_ppm`` in ppm; ``max_shift`` the largest
    displacement (mm) of any of the docking's points between the two transforms;
    ``prediction`` the left-out point's target − transformed by the reduced solution (mm),
    a cross-validation residual. Rows of points without which the transform is not
    determined are NaN and named in ``undetermined``.
    """

    ids: tuple[str, ...]
    delta_rotation: np.ndarray
    delta_translation: np.ndarray
    delta_scale_ppm: np.ndarray
    max_shift: np.ndarray
    prediction: np.ndarray
    undetermined: tuple[str, ...] = ()

    @property
    def most_influential(self) -> str | None:
        """The point whose removal moves the transform most."""
        if not len(self.ids) or np.all(np.isnan(self.max_shift)):
            return None
        return self.ids[int(np.nanargmax(self.max_shift))]


@dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class HelmertEstimate(Helmert):
    """An estimated Helmert transform with its uncertainty and diagnostics.

    It is a :class:`Helmert` (apply, inverse, PROJ export); ``covariance`` is the
    a-posteriori one (scaled by the variance factor unless the estimate was asked not to).

    Attributes:
        covariance_apriori: (7, 7) from the given point covariances alone.
        variance_factor: a-posteriori σ̂0² (≈ 1 when the given sigmas are right); NaN
            without redundancy.
        redundancy: 3 × (docking points) − (estimated parameters).
        chi2: the weighted sum of squared residuals.
        global_test_p: probability of a χ² this large or larger if the sigmas are right.
        points: the per-point table (all points given, in their order).
        check: the check-point table (000 Table 6).
        suspect: the docking point named by data snooping — the largest |w| above
            ``critical_value`` — or None.
        alpha, critical_value: the w-test's significance level (two-sided) and threshold.
        leave_one_out: the leave-one-out view, or None if not computed.
        estimated: names of the estimated parameters (of "rotation", "rx", "ry", "rz",
            "tx", "ty", "tz", "scale").
        locked: (name, value) of locked parameters, scale included when fixed.
        robust: whether IGG reweighting was used; iterations: outer iterations taken.
        condition_number: of the column-equilibrated normal matrix.
        notes: remarks for the user (assumed sigmas, rejected points, odd geometry).
        suspects: the docking points data snooping names: one (the ``suspect``), or two
            whose |w| are within 10 % of each other (then ``suspect`` is None: the data
            cannot tell which is wrong), or none.
    """

    covariance_apriori: np.ndarray
    variance_factor: float
    redundancy: int
    chi2: float
    global_test_p: float
    points: PointTable
    check: CheckTable
    suspect: str | None
    alpha: float
    critical_value: float
    leave_one_out: LeaveOneOut | None
    estimated: tuple[str, ...]
    locked: tuple[tuple[str, float], ...]
    robust: bool
    iterations: int
    condition_number: float
    notes: tuple[str, ...] = ()
    suspects: tuple[str, ...] = ()

    @property
    def global_test_passed(self) -> bool:
        """``global_test_p ≥ alpha``; False without redundancy (nothing checks the points)."""
        return bool(np.isfinite(self.global_test_p) and self.global_test_p >= self.alpha)

    @property
    def rejected(self) -> tuple[str, ...]:
        """Docking points the robust estimate gave weight 0."""
        p = self.points
        return tuple(
            i for i, u, w in zip(p.ids, p.use, p.weights, strict=True) if u == "docking" and w == 0
        )

    @property
    def diagnostics(self) -> SolveDiagnostics:
        """How the solve went. The weight iteration never raises at its cap: it stops and
        keeps the best consistent state, so ``converged`` is True for every result."""
        return SolveDiagnostics(
            True,
            self.iterations,
            self.variance_factor,
            self.redundancy,
            self.global_test_p,
            self.alpha,
            self.notes,
        )

    def summary(self) -> str:
        """One line for logs: the transform's size and how the solve went."""
        rejected = f", rejected {', '.join(self.rejected)}" if self.rejected else ""
        return (
            f"docking on {int(sum(u == 'docking' for u in self.points.use))} points"
            f"{rejected}, {len(self.check)} check points; {self.diagnostics.summary()}"
        )

    @property
    def std(self) -> np.ndarray:
        """Standard deviations of (ε, t, scale) — see :meth:`parameters` for the angles."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def transform(self) -> Helmert:
        """The plain transform (with its covariance), without the diagnostics."""
        return Helmert(self.rotation, self.translation, self.scale, True, self.covariance)


# ---------------------------------------------------------------------------- inputs
def _as_ids(ids, n: int) -> tuple[str, ...]:
    if ids is None:
        return tuple(f"{k + 1}" for k in range(n))
    ids = tuple(str(i).strip() for i in ids)
    if len(ids) != n:
        raise InputError(f"{len(ids)} point names were given for {n} points.")
    seen: dict[str, int] = {}
    for k, name in enumerate(ids):
        if not name:
            raise InputError(f"Point {k + 1} has an empty name.")
        if name in seen:
            raise InputError(
                f"Point name {name!r} is used twice (points {seen[name] + 1} and {k + 1}).",
                "Give every common point its own name.",
            )
        seen[name] = k
    return ids


def _as_uses(use, ids: tuple[str, ...]) -> tuple[str, ...]:
    if use is None:
        return ("docking",) * len(ids)
    if isinstance(use, dict):
        unknown = sorted(set(map(str, use)) - set(ids))
        if unknown:
            raise InputError(
                f"Point use was given for unknown point(s): {', '.join(unknown)}.",
                "Check the point names against the common points.",
            )
        use = [use.get(i, "docking") for i in ids]
    uses = tuple(str(u) for u in use)
    if len(uses) != len(ids):
        raise InputError(f"{len(uses)} point uses were given for {len(ids)} points.")
    bad = sorted({u for u in uses if u not in POINT_USES})
    if bad:
        raise InputError(
            f"Unknown point use(s): {', '.join(bad)}.", "Use 'docking', 'check' or 'off'."
        )
    return uses


def _as_covariances(value, n: int, name: str) -> np.ndarray:
    """Point covariances (n, 3, 3) in mm² from σ (scalar, (n,), (n, 3)) or (n, 3, 3)."""
    if value is None:
        return np.zeros((n, 3, 3))
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise InputError(f"The {name} uncertainties contain NaN or infinity.")
    if a.ndim == 0 or a.shape in ((n,), (n, 3)):
        if np.any(a < 0):
            raise InputError(f"The {name} standard deviations must not be negative.")
        sig = np.broadcast_to(a.reshape(-1, 1) if a.ndim == 1 else a, (n, 3))
        cov = np.zeros((n, 3, 3))
        cov[:, [0, 1, 2], [0, 1, 2]] = sig**2
        return cov
    if a.shape == (n, 3, 3):
        if np.abs(a - a.transpose(0, 2, 1)).max() > 1e-9 * max(np.abs(a).max(), 1e-300):
            raise InputError(f"The {name} covariance matrices are not symmetric.")
        if np.linalg.eigvalsh(a).min() < -1e-9 * max(np.abs(a).max(), 1e-300):
            raise InputError(f"A {name} covariance matrix is not positive semi-definite.")
        return a.copy()
    raise InputError(
        f"The {name} uncertainty has shape {a.shape}; give σ in mm as a scalar, ({n},) or "
        f"({n}, 3), or covariances in mm² as ({n}, 3, 3)."
    )


def _check_units(source: np.ndarray, target: np.ndarray, weights: np.ndarray) -> None:
    w = weights / weights.sum()
    spread_s = np.sqrt(w @ np.sum((source - w @ source) ** 2, axis=1))
    spread_t = np.sqrt(w @ np.sum((target - w @ target) ** 2, axis=1))
    if spread_s == 0.0 or spread_t == 0.0:
        return  # coincident points: reported as geometry, not units
    ratio = spread_t / spread_s
    for factor, what in _UNIT_MIXUPS.items():
        for r, side in ((factor, "target"), (1.0 / factor, "source")):
            if abs(np.log(ratio / r)) < 0.05:
                raise InputError(
                    f"The {side} points spread {ratio:.4g} times as far as the other set: "
                    f"this looks like {what} (mixed units).",
                    "Give both point sets in millimetres; check the unit chosen at import.",
                )


# ---------------------------------------------------------------------------- the model
class _Parametrization:
    """Maps the free parameter vector p onto (R, t, s) and d(ε, t, s)/dp.

    Every parameter is an increment from the current base (re-based on each outer
    iteration), so least_squares starts at 0 and its relative tolerances mean something.
    Without rotation locks the rotation is a left increment on SO(3), ``R = exp([δ]×) R0``
    (no singularities); with any angle locked it is the position-vector angles
    ``R = Rx(rx) Ry(ry) Rz(rz)`` with the locked ones held at their values.
    """

    def __init__(self, R0, t0, s0, locks: dict[str, float], scale_free: bool):
        self.euler = any(k in locks for k in ("rx", "ry", "rz"))
        self.angle_free = np.array([k not in locks for k in ("rx", "ry", "rz")])
        self.t_free = np.array([k not in locks for k in ("tx", "ty", "tz")])
        self.scale_free = scale_free
        self.locks = locks
        self.rebase(R0, t0, s0)

    def rebase(self, R, t, s) -> None:
        self.angles0 = angles_from_rotation(R, "position_vector")
        for k, name in enumerate(("rx", "ry", "rz")):
            if name in self.locks:
                self.angles0[k] = self.locks[name]
        self.R0 = rotation_from_angles(self.angles0, "position_vector") if self.euler else R
        self.t0 = np.array(t, dtype=float)
        for k, name in enumerate(("tx", "ty", "tz")):
            if name in self.locks:
                self.t0[k] = self.locks[name]
        self.s0 = float(s)

    @property
    def names(self) -> tuple[str, ...]:
        rot = [n for n, f in zip(("rx", "ry", "rz"), self.angle_free, strict=True) if f]
        trans = [n for n, f in zip(("tx", "ty", "tz"), self.t_free, strict=True) if f]
        return (
            *(rot if self.euler else ["rotation"]),
            *trans,
            *(["scale"] if self.scale_free else []),
        )

    @property
    def n_rotation(self) -> int:
        return int(self.angle_free.sum()) if self.euler else 3

    @property
    def size(self) -> int:
        return self.n_rotation + int(self.t_free.sum()) + int(self.scale_free)

    def decode(self, p):
        """(R, t, s, M) with ``d(ε, t, s) = M dp``."""
        M = np.zeros((7, self.size))
        k = self.n_rotation
        if self.euler:
            angles = self.angles0.copy()
            angles[self.angle_free] += p[:k]
            R = rotation_from_angles(angles, "position_vector")
            M[:3, :k] = angle_rates(angles, "position_vector")[:, self.angle_free]
        else:
            delta_R, J_l = rodrigues_with_jacobian(p[:3])
            R = delta_R @ self.R0
            M[:3, :3] = J_l
        t = self.t0.copy()
        for axis in np.flatnonzero(self.t_free):
            t[axis] += p[k]
            M[3 + axis, k] = 1.0
            k += 1
        s = self.s0
        if self.scale_free:
            s += float(p[k])
            M[6, k] = 1.0
        return R, t, s, M


def _whitening(cov_target, cov_source, R, s, weights) -> np.ndarray:
    """W_i with W_iᵀ W_i = w_i (Σt_i + s² R Σs_i Rᵀ)⁻¹: point errors on both sides, mapped
    through the transform (exact for the Gauss–Helmert model, which is affine in the
    source points, once the weights are re-evaluated at the solution)."""
    C = cov_target + (s * s) * (R @ cov_source @ R.T)
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        return None
    return np.linalg.inv(L) * np.sqrt(weights)[:, None, None]


def _design(R, s, x):
    """d(residual)/d(ε, t, s) per point, (n, 3, 7), for residual = y − t − s R x."""
    Rx = x @ R.T
    A = np.empty((len(x), 3, 7))
    A[:, :, :3] = s * skew(Rx)
    A[:, :, 3:6] = -np.eye(3)
    A[:, :, 6] = -Rx
    return A


class _Problem:
    """Whitened residuals and Jacobian of the docking points for least_squares."""

    def __init__(self, x, y, W, param: _Parametrization):
        self.x, self.y, self.W, self.param = x, y, W, param

    def residuals(self, p):
        R, t, s, _ = self.param.decode(p)
        r = self.y - t - s * (self.x @ R.T)
        return (self.W @ r[:, :, None]).ravel()

    def jacobian(self, p):
        R, _, s, M = self.param.decode(p)
        return (self.W @ (_design(R, s, self.x) @ M)).reshape(-1, M.shape[1])


def _initial_transform(x, y, weights, locks, scale_free, scale_value):
    """Closed-form start: Umeyama (``fit_similarity``), or a 2-D fit about Z when the tilt
    (rx, ry) is locked — which also works from 2 points and from points on a line."""
    if "rx" in locks and "ry" in locks:
        tilt = rotation_from_angles([locks["rx"], locks["ry"], 0.0], "position_vector")
        w = weights / weights.sum()
        yl = y @ tilt  # Tᵀ y: undo the locked tilt
        xc, yc = x - w @ x, yl - w @ yl
        horizontal = np.sqrt(w @ np.sum(xc[:, :2] ** 2, axis=1))
        if horizontal < 1e-6 * max(np.abs(x).max(), 1.0):
            raise GeometryError(
                "The docking points lie on one vertical line, so the rotation about Z "
                "cannot be determined.",
                "Use points spread out horizontally.",
            )
        cross = w @ (xc[:, 0] * yc[:, 1] - xc[:, 1] * yc[:, 0])
        dot = w @ (xc[:, 0] * yc[:, 0] + xc[:, 1] * yc[:, 1])
        rz = locks.get("rz", np.arctan2(cross, dot))
        R = tilt @ rotation_from_angles([0.0, 0.0, rz], "position_vector")
        if scale_free:
            s = float(np.sqrt((w @ np.sum(yc**2, axis=1)) / (w @ np.sum(xc**2, axis=1))))
        else:
            s = scale_value
    else:
        if scale_free:
            R, _, s = fit_similarity(x, y, weights, with_scale=True)
        else:
            R, _, _ = fit_similarity(scale_value * x, y, weights, with_scale=False)
            s = scale_value
    w = weights / weights.sum()
    t = w @ y - s * (w @ x) @ R.T
    return R, t, s


def _mirror_check(x, y, weights, scale_free, R, t, s) -> None:
    """Refuse point sets that only a reflection maps onto each other (N and E swapped, or
    a left-handed coordinate file): no rotation can fit them, and the fit would mislead."""
    if len(x) < 4 or geometry_ratios(x)[1] < 1e-3:
        return  # 3 points, or coplanar ones, match their mirror image by a rotation
    mirror = np.diag([1.0, 1.0, -1.0])
    Rm, tm, sm = fit_similarity(x @ mirror, y, weights, with_scale=scale_free)
    proper = np.sqrt(np.mean(np.sum((y - t - s * x @ R.T) ** 2, axis=1)))
    mirrored = np.sqrt(np.mean(np.sum((y - tm - sm * (x @ mirror) @ Rm.T) ** 2, axis=1)))
    if mirrored < 0.1 * proper:
        raise GeometryError(
            f"The two point sets are mirror images of each other: the best rotation leaves "
            f"{proper:.1f} mm RMS, a reflection would leave {mirrored:.1f} mm.",
            "Check the column order of the control-point file (North and East swapped?) "
            "or a left-handed coordinate system.",
        )


# ---------------------------------------------------------------------------- solving
@dataclass(frozen=True)
class _Setup:
    """What stays fixed while a docking is solved (and re-solved for leave-one-out)."""

    locks: dict
    scale_free: bool
    scale_value: float
    max_iterations: int


def _solve(x, y, cov_t, cov_s, weights, setup: _Setup, start=None):
    """Weighted least squares for (R, t, s) from the docking points.

    The weights of each point, ``(Σt + s² R Σs Rᵀ)⁻¹``, depend on the transform when the
    source points carry covariance; they are re-evaluated at each solution until the
    transformed points move by less than 1e-9 mm (relative 1e-13 for large coordinates).
    """
    if start is None:
        spread = np.trace(cov_t, axis1=1, axis2=2) + np.trace(cov_s, axis1=1, axis2=2)
        closed_form_weights = weights / np.where(spread > 0, spread, 1.0)
        R, t, s = _initial_transform(
            x, y, closed_form_weights, setup.locks, setup.scale_free, setup.scale_value
        )
    else:
        R, t, s = start
    param = _Parametrization(R, t, s, setup.locks, setup.scale_free)
    R, t, s = param.R0, param.t0, param.s0
    has_source_cov = bool(np.any(cov_s))
    # Settled once the points move by a ten-thousandth of their smallest σ (or by rounding):
    # a blunder of metres leaves least_squares' own rounding above an absolute 1e-9 mm.
    spread = np.sqrt(np.trace(cov_t, axis1=1, axis2=2) + np.trace(cov_s, axis1=1, axis2=2))
    positive = spread[spread > 0]
    tolerance = max(
        1e-9 + 1e-13 * float(np.abs(y).max()), 1e-4 * float(positive.min()) if positive.size else 0
    )
    moved = np.inf
    iteration = 0
    while iteration < setup.max_iterations:
        iteration += 1
        W = _whitening(cov_t, cov_s, R, s, weights)
        if W is None:
            raise InputError(
                "A docking point has no uncertainty on either side (σ = 0), so it cannot "
                "be weighted.",
                "Give the control points a standard deviation greater than zero.",
            )
        problem = _Problem(x, y, W, param)
        sol = optimize.least_squares(
            problem.residuals,
            np.zeros(param.size),
            jac=problem.jacobian,
            method="lm",
            x_scale="jac",
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
            max_nfev=100 * (param.size + 1),
        )
        if sol.status <= 0 or not np.all(np.isfinite(sol.x)):
            raise ConvergenceError(
                f"The Helmert adjustment did not converge ({sol.message}).",
                "Check the point pairs for gross errors (wrong IDs), then solve again.",
            )
        R_new, t_new, s_new, _ = param.decode(sol.x)
        moved = np.abs((t_new - t) + x @ (s_new * R_new - s * R).T).max()
        R, t, s = R_new, t_new, s_new
        param.rebase(R, t, s)
        if not has_source_cov or moved < tolerance:
            break
    # At the cap the weights are those of the last solution: a fixed point that rounding
    # keeps from settling further moves the points by far less than their σ.
    if not (s > 0):
        raise GeometryError(
            "The points fit no proper transform: the best fit would turn the transmitter's "
            "frame inside out (a negative scale). Point IDs are probably swapped, or points "
            "come from another site.",
            "Check the pairing of measured and control points (the docking page proposes "
            "pairings that fit), or compute with the robust option.",
        )
    return R, t, s, param, iteration


@dataclass(frozen=True)
class _Assessment:
    cov_apriori: np.ndarray
    chi2: float
    redundancy: int
    condition_number: float
    residuals: np.ndarray
    residual_std: np.ndarray
    w: np.ndarray
    statistic: np.ndarray
    dof: np.ndarray
    local_redundancy: np.ndarray
    mdb: np.ndarray
    prediction_cov: np.ndarray


def _checked_normal_matrix(J: np.ndarray) -> tuple[np.ndarray, float]:
    """``JᵀJ`` of a whitened Jacobian and the condition number of its column-equilibrated
    form; GeometryError when the docking points do not determine the parameters."""
    Nmat = J.T @ J
    d = np.sqrt(np.diag(Nmat))
    if np.any(d == 0):
        raise GeometryError(
            "The docking points do not determine every parameter of the transform.",
            "Use more points, spread in all three directions, or lock the parameters "
            "the points cannot determine.",
        )
    eig = np.linalg.eigvalsh(Nmat / np.outer(d, d))
    condition = float(eig[-1] / eig[0]) if eig[0] > 0 else np.inf
    if not condition < 1e12:
        raise GeometryError(
            "The docking points do not determine the transform: the geometry is degenerate "
            "(collinear or coincident points for the parameters estimated).",
            "Use at least three points that span a triangle, or lock rotations the points "
            "cannot determine.",
        )
    return Nmat, condition


def _assess(x, y, cov_t, cov_s, weights, q, docking, R, t, s, param, delta0):
    """Covariance and per-point statistics of the solution (a-priori σ0 = 1).

    One formula serves every point. With whitened residual e_i, Jacobian J_i and
    ``N = Σ_docking q_j J_jᵀ J_j``, let ``H_i = J_i N⁻¹ J_iᵀ``. A point of weight q_i has
    ``Cov(e_i) = (I − q H)(I + (1 − q) H)``: ``I − H`` for a docking point (Baarda), ``I + H``
    for a point outside the estimate (check, off or rejected: a prediction). Its test
    against a bias along coordinate c is then ``w = cᵀWᵀ(I + (1 − q)H)⁻¹e / √(cᵀWᵀ(I − qH)
    (I + (1 − q)H)⁻¹Wc)``, which is Baarda's w for q = 1 and the standardized discrepancy for
    q = 0, and the point test ``T = eᵀ[(I + (1 − q)H)(I − qH)]⁻¹e`` ~ χ²(rank).
    """
    W = _whitening(cov_t, cov_s, R, s, weights)
    if W is None:
        raise InputError(
            "A point has no uncertainty on either side (σ = 0).",
            "Give the points a standard deviation greater than zero.",
        )
    _, _, _, M = param.decode(np.zeros(param.size))
    residuals = y - t - s * (x @ R.T)
    e = (W @ residuals[:, :, None])[:, :, 0]
    J = W @ (_design(R, s, x) @ M)
    used = docking & (q > 0)
    Jq = J[used].reshape(-1, J.shape[2]) * np.sqrt(np.repeat(q[used], 3))[:, None]
    Nmat, condition = _checked_normal_matrix(Jq)
    Q = np.linalg.inv(Nmat)
    H = (J @ Q) @ J.transpose(0, 2, 1)
    h, V = np.linalg.eigh(H)
    h = np.clip(h, 0.0, None)
    qq = np.where(docking, q, 0.0)[:, None]
    grow = 1.0 + (1.0 - qq) * h  # eigenvalues of I + (1 − q)H
    shrink = 1.0 - qq * h  # eigenvalues of I − qH
    testable = shrink > 1e-8
    e_rot = (V.transpose(0, 2, 1) @ e[:, :, None])[:, :, 0]
    statistic = np.sum(
        np.where(testable, e_rot**2 / (grow * np.where(testable, shrink, 1.0)), 0.0), axis=1
    )
    dof = testable.sum(axis=1)

    def through(fn_of_eigs):  # V diag(f) Vᵀ, batched
        return (V * fn_of_eigs[:, None, :]) @ V.transpose(0, 2, 1)

    WT = W.transpose(0, 2, 1)
    numerator = (WT @ (through(1.0 / grow) @ e[:, :, None]))[:, :, 0]
    denominator_sq = np.diagonal(WT @ through(shrink / grow) @ W, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(
            denominator_sq > 1e-12 * np.diagonal(WT @ W, axis1=1, axis2=2),
            numerator / np.sqrt(denominator_sq),
            np.nan,
        )
        mdb = np.where(np.isfinite(w) & docking[:, None], delta0 / np.sqrt(denominator_sq), np.nan)
    L = np.linalg.inv(W)  # Wᵀ W = P ⇒ C = W⁻¹ W⁻ᵀ
    residual_cov = L @ through(shrink * grow) @ L.transpose(0, 2, 1)
    residual_std = np.sqrt(np.clip(np.diagonal(residual_cov, axis1=1, axis2=2), 0.0, None))
    prediction_cov = L @ through(1.0 + h) @ L.transpose(0, 2, 1)
    local_redundancy = np.where(docking, np.sum(shrink, axis=1), np.nan)
    redundancy = 3 * int(used.sum()) - param.size
    chi2 = float(np.sum(q[used] * np.sum(e[used] ** 2, axis=1)))
    return _Assessment(
        cov_apriori=M @ Q @ M.T,
        chi2=chi2,
        redundancy=redundancy,
        condition_number=condition,
        residuals=residuals,
        residual_std=residual_std,
        w=w,
        statistic=statistic,
        dof=dof,
        local_redundancy=local_redundancy,
        mdb=mdb,
        prediction_cov=prediction_cov,
    )


def _leave_one_out(x, y, cov_t, cov_s, weights, setup, ids, R, t, s) -> LeaveOneOut:
    n = len(x)
    full = Helmert(R, t, s)
    d_rot = np.full((n, 3), np.nan)
    d_t = np.full((n, 3), np.nan)
    d_s = np.full(n, np.nan)
    shift = np.full(n, np.nan)
    prediction = np.full((n, 3), np.nan)
    undetermined = []
    minimum = 2 if ("rx" in setup.locks and "ry" in setup.locks) else 3
    for k in range(n):
        keep = np.arange(n) != k
        if keep.sum() < minimum:
            undetermined.append(ids[k])
            continue
        try:
            Rk, tk, sk, param, _ = _solve(
                x[keep], y[keep], cov_t[keep], cov_s[keep], weights[keep], setup, (R, t, s)
            )
            # The reduced set must still determine the transform.
            W = _whitening(cov_t[keep], cov_s[keep], Rk, sk, weights[keep])
            problem = _Problem(x[keep], y[keep], W, param)
            _checked_normal_matrix(problem.jacobian(np.zeros(param.size)))
        except (GeometryError, ConvergenceError):
            undetermined.append(ids[k])
            continue
        reduced = Helmert(Rk, tk, sk)
        d_rot[k] = Rotation.from_matrix(Rk @ R.T).as_rotvec()
        d_t[k] = tk - t
        d_s[k] = (sk - s) / PPM
        shift[k] = np.linalg.norm(reduced.apply(x) - full.apply(x), axis=1).max()
        prediction[k] = y[k] - reduced.apply(x[k])
    return LeaveOneOut(ids, d_rot, d_t, d_s, shift, prediction, tuple(undetermined))


# Two largest |w| closer than this share of the larger: the data cannot tell which is wrong.
AMBIGUITY_RATIO = 0.9


@dataclass
class _Inputs:
    """A docking's validated inputs (set up once by :func:`_set_up`)."""

    X: np.ndarray
    Y: np.ndarray
    names: tuple[str, ...]
    uses: tuple[str, ...]
    docking: np.ndarray
    finite: np.ndarray
    w_user: np.ndarray
    cov_t: np.ndarray
    cov_s: np.ndarray
    setup: _Setup
    minimum: int
    n_params: int
    robust: bool | str
    igg: tuple[float, float]
    alpha: float
    power: float
    leave_one_out: bool | None
    scale_by_variance_factor: bool
    notes: list


@dataclass
class _Fit:
    """The solved transform of the docking points with their final weights ``q``."""

    R: np.ndarray
    t: np.ndarray
    s: float
    param: _Parametrization
    q: np.ndarray
    iterations: int


def estimate(
    source,
    target,
    scale: bool | float = True,
    *,
    ids=None,
    use=None,
    weights=None,
    source_covariance=None,
    target_covariance=None,
    lock: dict[str, float] | None = None,
    robust: bool | str = False,
    igg: tuple[float, float] = (1.5, 3.0),
    alpha: float = 0.001,
    power: float = 0.8,
    leave_one_out: bool | None = None,
    scale_by_variance_factor: bool = True,
    max_iterations: int = 50,
) -> HelmertEstimate:
    """Estimate ``target ≈ t + s R source`` from common points (000 §4.2.2).

    A closed-form similarity (Umeyama, centroid-reduced, no reflections —
    :func:`core.geometry.rotations.fit_similarity`) starts a weighted least-squares
    adjustment with the covariances of both point sets, so that large rotations (000 Table
    5: 51° about Z) need no approximate values.

    Parameters
    ----------
    source, target : array_like (N, 3)
        The points in the source frame (e.g. ``tx``, from posture sets) and the same points
        in the target frame (``site``, total station), mm.
    scale : bool or float
        True estimates the scale (7 parameters); False holds it at 1 (6, rigid); a number
        holds it at that factor.
    ids : sequence of str, optional
        Point names (default "1", "2", …).
    use : sequence or dict, optional
        Per point "docking", "check" or "off" — a sequence, or a dict {name: use} (unnamed
        points dock).
    weights : array_like (N,), optional
        Factors on each point's weight (default 1).
    source_covariance, target_covariance : float or array_like, optional
        σ in mm as a scalar, (N,) or (N, 3), or covariances in mm² as (N, 3, 3). With
        neither given, target points get σ = ``DEFAULT_TARGET_SIGMA`` and the notes say so.
    lock : dict, optional
        Parameters held fixed, {name: value} with names of ``LOCKABLE`` — e.g.
        ``{"rx": 0, "ry": 0}`` for a levelled transmitter (rotation about Z only, which also
        works from 2 points). Angles are position-vector angles in rad, translations in mm.
    robust : bool or {"consensus", "igg"}
        True or "consensus": start from the 3-point subset most points agree with
        (:mod:`core.docking.consensus`), then reject (weight 0) one point at a time by data
        snooping until the points kept pass the global test, re-admitting rejected points
        that fit; "igg": iteratively reweight with IGG weights (001 eq 42) of the
        standardized point statistics, ``igg`` = (c, b) in standard deviations, started
        from the consensus. Both stop at ``max_iterations`` with the best state.
    igg : (float, float)
        IGG's thresholds c and b.
    alpha : float
        Significance level of the w-test and the global test (two-sided; 0.001 →
        |w| > 3.29).
    power : float
        Power for the minimal detectable biases.
    leave_one_out : bool, optional
        Compute the leave-one-out view (default: with ≤ 100 docking points).
    scale_by_variance_factor : bool
        Scale the covariance by σ̂0² (when there is redundancy).
    max_iterations : int
        Bound on the robust iteration.

    Returns
    -------
    HelmertEstimate
        The transform (a :class:`Helmert`) with its covariance, the per-point table
        (residuals, w-tests, MDBs, weights), the check points (000 Table 6), the suspects,
        the global test and the solve's ``diagnostics``.

    Raises
    ------
    InputError, TooFewObservationsError, GeometryError
        Shapes that do not fit, too few docking points, points that cannot fix a
        transform (collinear, a mirror image, a negative scale) — each said about the points.

    Examples
    --------
    Six points 51° apart about Z, one measured on the wrong mark (300 mm off):

    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> rng = np.random.default_rng(0)
    >>> tx = rng.uniform(-20000, 20000, size=(6, 3))
    >>> R = Rotation.from_rotvec([0, 0, 0.889]).as_matrix()
    >>> site = (tx @ R.T) * (1 + 20e-6) + [113526.6, 97152.5, 8704.9]
    >>> site = site + rng.normal(scale=1.0, size=(6, 3))
    >>> site[4] += [0.0, 300.0, 0.0]
    >>> plain = estimate(tx, site, ids=list("ABCDEF"), source_covariance=0.5,
    ...                  target_covariance=1.0)
    >>> plain.global_test_passed, plain.suspect
    (False, 'E')
    >>> robust = estimate(tx, site, ids=list("ABCDEF"), source_covariance=0.5,
    ...                   target_covariance=1.0, robust=True)
    >>> robust.rejected, robust.global_test_passed, round(float(robust.angles()[2]), 3)
    (('E',), True, 0.889)
    """
    inputs = _set_up(
        source, target, scale, ids, use, weights, source_covariance, target_covariance, lock,
        robust, igg, alpha, power, leave_one_out, scale_by_variance_factor, max_iterations,
    )  # fmt: skip
    fit = _fit(inputs)
    return _report(inputs, fit)


def _set_up(
    source, target, scale, ids, use, weights, source_covariance, target_covariance, lock,
    robust, igg, alpha, power, leave_one_out, scale_by_variance_factor, max_iterations,
) -> _Inputs:  # fmt: skip
    """Validate the inputs of :func:`estimate` (every error names what to fix)."""
    X = np.array(source, dtype=float)
    Y = np.array(target, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3 or X.shape != Y.shape:
        raise InputError(
            f"Source and target must both have shape (N, 3); got {X.shape} and {Y.shape}."
        )
    n = len(X)
    names = _as_ids(ids, n)
    uses = _as_uses(use, names)
    w_user = np.ones(n) if weights is None else np.array(weights, dtype=float).reshape(-1)
    if w_user.shape != (n,) or not np.all(np.isfinite(w_user)) or np.any(w_user <= 0):
        raise InputError(
            "Point weights must be positive and finite, one per point.",
            "To leave a point out, set its use to 'off' instead of weight 0.",
        )
    notes: list[str] = []
    if source_covariance is None and target_covariance is None:
        target_covariance = DEFAULT_TARGET_SIGMA
        notes.append(
            f"No point uncertainties were given: target points were taken as "
            f"σ = {DEFAULT_TARGET_SIGMA:g} mm per coordinate, source points as exact."
        )
    cov_t = _as_covariances(target_covariance, n, "target")
    cov_s = _as_covariances(source_covariance, n, "source")

    scale_free, scale_value, locks = _model_options(scale, lock, alpha, power, robust)

    uses_arr = np.array(uses)
    docking = uses_arr == "docking"
    compared = uses_arr != "off"
    finite = np.isfinite(X).all(axis=1) & np.isfinite(Y).all(axis=1)
    broken = [names[k] for k in np.flatnonzero(compared & ~finite)]
    if broken:
        raise InputError(
            f"Point(s) {', '.join(broken)} have missing (NaN) or infinite coordinates.",
            "Measure them again, or set their use to 'off'.",
        )
    minimum = 2 if ("rx" in locks and "ry" in locks) else 3
    n_dock = int(docking.sum())
    if n_dock < minimum:
        raise TooFewObservationsError(
            f"{n_dock} docking point(s) were given; the transform needs at least {minimum} "
            "common points.",
            "Measure more control points with both instruments, or mark check points as "
            "docking points.",
        )
    xd, yd = X[docking], Y[docking]
    if minimum == 3:
        for pts, side in ((xd, "source"), (yd, "target")):
            if geometry_ratios(pts)[0] < 1e-6:
                raise GeometryError(
                    f"The {side} docking points are coincident or lie on one line, so the "
                    "rotation about that line cannot be determined.",
                    "Use at least three docking points that span a triangle.",
                )
    _check_units(xd, yd, w_user[docking])
    n_params = (
        3
        - sum(k in locks for k in ("rx", "ry", "rz"))
        + 3
        - sum(k in locks for k in ("tx", "ty", "tz"))
        + int(scale_free)
    )
    if 3 * n_dock < n_params:
        raise TooFewObservationsError(
            f"{n_dock} docking points give {3 * n_dock} coordinates for {n_params} parameters.",
            "Measure more control points, or lock parameters.",
        )
    return _Inputs(
        X, Y, names, uses, docking, finite, w_user, cov_t, cov_s,
        _Setup(locks, scale_free, scale_value, max_iterations), minimum, n_params,
        "consensus" if robust is True else robust, tuple(igg), float(alpha), float(power),
        leave_one_out, bool(scale_by_variance_factor), notes,
    )  # fmt: skip


def _model_options(scale, lock, alpha, power, robust) -> tuple[bool, float, dict]:
    """Validate the options of the model and its tests: ``(scale_free, scale_value, locks)``."""
    if isinstance(scale, bool):
        scale_free, scale_value = scale, 1.0
    else:
        scale_free, scale_value = False, float(scale)
        if not (np.isfinite(scale_value) and scale_value > 0):
            raise InputError(f"A fixed scale must be a positive factor; got {scale!r}.")
    locks = {} if lock is None else dict(lock)
    for key, value in locks.items():
        if key not in LOCKABLE:
            raise InputError(
                f"Cannot lock {key!r}.", f"Lockable parameters: {', '.join(LOCKABLE)}."
            )
        if not np.isfinite(float(value)):
            raise InputError(f"The locked value of {key} must be a finite number.")
        locks[key] = float(value)
    if not 0.0 < alpha < 0.5:
        raise InputError(f"The significance level must lie in (0, 0.5); got {alpha}.")
    if not 0.0 < power < 1.0:
        raise InputError(f"The test power must lie in (0, 1); got {power}.")
    if not (isinstance(robust, bool) or robust in ("consensus", "igg")):
        raise InputError(
            f"Unknown robust option {robust!r}.",
            "Use False, True (consensus and rejection), 'consensus' or 'igg'.",
        )
    return scale_free, scale_value, locks


def _fit(inputs: _Inputs) -> _Fit:
    """Solve the docking points: least squares, or one of the robust schemes."""
    d = inputs.docking
    xd, yd, cov_td, cov_sd, w_d = (
        inputs.X[d], inputs.Y[d], inputs.cov_t[d], inputs.cov_s[d], inputs.w_user[d]
    )  # fmt: skip
    setup = inputs.setup
    R, t, s, param, iterations = _solve(xd, yd, cov_td, cov_sd, w_d, setup)
    _mirror_check(xd, yd, w_d, setup.scale_free, R, t, s)
    q = np.ones(len(xd))
    if not inputs.robust:
        return _Fit(R, t, s, param, q, iterations)
    start = _consensus_start(inputs, xd, yd, cov_td, cov_sd)
    if start is not None:
        q = start.inliers.astype(float)
        R, t, s, param, more = _solve(
            xd[start.inliers], yd[start.inliers], cov_td[start.inliers], cov_sd[start.inliers],
            w_d[start.inliers], setup, (start.rotation, start.translation, start.scale),
        )  # fmt: skip
        iterations += more
    fit = _Fit(R, t, s, param, q, iterations)
    if inputs.robust == "igg":
        return _igg_reweight(inputs, fit, xd, yd, cov_td, cov_sd, w_d)
    return _reject_until_consistent(inputs, fit, xd, yd, cov_td, cov_sd, w_d)


def _consensus_start(inputs: _Inputs, xd, yd, cov_td, cov_sd) -> Consensus | None:
    """The consensus of the docking points when a majority agrees (else the sigmas, not a
    few points, are wrong, and the robust schemes start from least squares)."""
    if inputs.setup.locks or len(xd) < 4:
        return None
    tolerance = point_tolerance(cov_td, cov_sd, inputs.alpha)
    found = consensus(
        xd, yd, tolerance, scale_free=inputs.setup.scale_free,
        scale_value=inputs.setup.scale_value,
    )  # fmt: skip
    if found is None or 2 * found.inliers.sum() <= len(xd) or found.inliers.all():
        return None
    return found


def _kept_enough(inputs: _Inputs, keep: np.ndarray) -> bool:
    return keep.sum() >= inputs.minimum and 3 * keep.sum() > inputs.n_params


def _reject_until_consistent(inputs: _Inputs, fit: _Fit, xd, yd, cov_td, cov_sd, w_d) -> _Fit:
    """Hard rejection: re-admit rejected points that fit, else reject the kept point with
    the largest |w| (outside the robust spread of them all), until the kept points pass
    the global test. Every weight pattern is visited at most once and the loop stops at
    ``max_iterations``, so it always ends; it returns the last consistent state (or the
    last state when none was)."""
    delta0 = noncentrality(inputs.alpha, inputs.power)
    critical = critical_value(inputs.alpha)
    ones = np.ones(len(xd), dtype=bool)
    seen = {tuple(fit.q > 0)}
    best = fit
    for _ in range(inputs.setup.max_iterations):
        a = _assess(
            xd, yd, cov_td, cov_sd, w_d, fit.q, ones, fit.R, fit.t, fit.s, fit.param, delta0
        )
        w = np.nan_to_num(np.nanmax(np.abs(a.w), axis=1, initial=0.0), nan=0.0)
        kept = fit.q > 0
        p = float(stats.chi2.sf(a.chi2, a.redundancy)) if a.redundancy > 0 else 1.0
        consistent = p >= inputs.alpha and not np.any(w[kept] > critical)
        if consistent:
            best = fit
        readmit = ~kept & (w <= critical)
        if consistent and readmit.any():
            q = np.where(readmit, 1.0, fit.q)
        elif consistent:
            break
        else:
            spread = max(1.0, float(np.median(w[kept])) / 0.6745)
            worst = int(np.argmax(np.where(kept, w, -np.inf)))
            q = fit.q.copy()
            q[worst] = 0.0
            if w[worst] <= critical * spread or not _kept_enough(inputs, q > 0):
                break  # the sigmas, not one point, are off: the global test says so
        key = tuple(q > 0)
        if key in seen:
            break
        seen.add(key)
        keep = q > 0
        R, t, s, param, more = _solve(
            xd[keep], yd[keep], cov_td[keep], cov_sd[keep], w_d[keep], inputs.setup,
            (fit.R, fit.t, fit.s),
        )  # fmt: skip
        fit = _Fit(R, t, s, param, q, fit.iterations + more)
    else:
        fit = best
    if best is not fit and _is_consistent(inputs, best, xd, yd, cov_td, cov_sd, w_d):
        return best
    return fit


def _is_consistent(inputs: _Inputs, fit: _Fit, xd, yd, cov_td, cov_sd, w_d) -> bool:
    ones = np.ones(len(xd), dtype=bool)
    delta0 = noncentrality(inputs.alpha, inputs.power)
    a = _assess(xd, yd, cov_td, cov_sd, w_d, fit.q, ones, fit.R, fit.t, fit.s, fit.param, delta0)
    return a.redundancy <= 0 or float(stats.chi2.sf(a.chi2, a.redundancy)) >= inputs.alpha


def _igg_reweight(inputs: _Inputs, fit: _Fit, xd, yd, cov_td, cov_sd, w_d) -> _Fit:
    """IGG reweighting (001 eq 42) of the point statistics; at its cap the last weights."""
    weights = RobustWeights("igg", *inputs.igg)
    delta0 = noncentrality(inputs.alpha, inputs.power)
    ones = np.ones(len(xd), dtype=bool)
    q = fit.q
    for _ in range(inputs.setup.max_iterations):
        a = _assess(xd, yd, cov_td, cov_sd, w_d, q, ones, fit.R, fit.t, fit.s, fit.param, delta0)
        u = np.nan_to_num(equivalent_normal_deviate(a.statistic, a.dof))
        # One gross error inflates every residual of a least-squares start, and IGG on
        # those would throw good points away. Until the solution has cleaned up, measure
        # u against its robust spread (the median of |z| is 0.674 for clean data).
        spread = np.median(u[q > 0]) / 0.6745 if np.any(q > 0) else 1.0
        # The reweighting every robust estimate uses: one rejection per round (the worst
        # point; a blunder inflates the others' statistics too), and a rejected point comes
        # back only once it fits well (u < c), so that none flips at b for ever.
        q_new, _ = weights.reweight((u / max(1.0, spread))[:, None], q[:, None], hysteresis=True)
        q_new = q_new[:, 0]
        keep = q_new > 0
        if not _kept_enough(inputs, keep):
            raise ConvergenceError(
                "Robust estimation rejected so many docking points that the rest cannot "
                "determine the transform.",
                "Check the point IDs and the sigmas: too many points disagree.",
            )
        if np.abs(q_new - q).max() < 1e-4:
            break
        q = q_new
        R, t, s, param, more = _solve(
            xd[keep], yd[keep], cov_td[keep], cov_sd[keep], (w_d * q)[keep], inputs.setup,
            (fit.R, fit.t, fit.s),
        )  # fmt: skip
        fit = _Fit(R, t, s, param, q, fit.iterations + more)
    return _Fit(fit.R, fit.t, fit.s, fit.param, q, fit.iterations)


def _report(inputs: _Inputs, fit: _Fit) -> HelmertEstimate:
    """Statistics over every point with coordinates — docking points with their final
    weight, check / off points as predictions (weight 0) — and the notes."""
    X, Y, n, docking = inputs.X, inputs.Y, len(inputs.X), inputs.docking
    names, notes = inputs.names, list(inputs.notes)
    R, t, s, param, q = fit.R, fit.t, fit.s, fit.param, fit.q
    rows = np.flatnonzero(inputs.finite)
    q_all = np.zeros(n)
    q_all[docking] = q
    delta0 = noncentrality(inputs.alpha, inputs.power)
    a = _assess(
        X[rows], Y[rows], inputs.cov_t[rows], inputs.cov_s[rows], inputs.w_user[rows],
        q_all[rows], docking[rows], R, t, s, param, delta0,
    )  # fmt: skip
    redundancy = a.redundancy
    variance_factor = a.chi2 / redundancy if redundancy > 0 else float("nan")
    factor = variance_factor if (inputs.scale_by_variance_factor and redundancy > 0) else 1.0
    global_p = float(stats.chi2.sf(a.chi2, redundancy)) if redundancy > 0 else float("nan")

    def full(values, fill=np.nan):
        out = np.full((n, *values.shape[1:]), fill, dtype=float)
        out[rows] = values
        return out

    transformed = t + s * (X @ R.T)
    points = PointTable(
        ids=names,
        use=inputs.uses,
        source=X,
        target=Y,
        transformed=transformed,
        residuals=Y - transformed,
        residual_std=full(a.residual_std),
        w=full(a.w),
        redundancy=full(a.local_redundancy),
        mdb=full(a.mdb),
        weights=q_all,
    )
    checks = (np.array(inputs.uses) == "check") & inputs.finite
    check = check_table(
        [names[k] for k in np.flatnonzero(checks)],
        Y[checks],
        transformed[checks],
        full(a.prediction_cov)[checks] * factor,
    )
    loo = _leave_one_out_view(inputs, fit)
    suspect, suspects = _snoop(inputs, points, q_all, loo, notes)
    if inputs.robust and np.any(q == 0):
        rejected = [names[k] for k in np.flatnonzero(docking)[q == 0]]
        how = "Robust estimation (IGG)" if inputs.robust == "igg" else "Robust estimation"
        notes.append(f"{how} rejected: {', '.join(rejected)} (weight 0).")
    notes.extend(_global_notes(inputs, redundancy, global_p, variance_factor, R, s))
    critical = critical_value(inputs.alpha)
    setup = inputs.setup
    return HelmertEstimate(
        rotation=R,
        translation=t,
        scale=s,
        exact=True,
        covariance=a.cov_apriori * factor,
        covariance_apriori=a.cov_apriori,
        variance_factor=variance_factor,
        redundancy=redundancy,
        chi2=a.chi2,
        global_test_p=global_p,
        points=points,
        check=check,
        suspect=suspect,
        alpha=inputs.alpha,
        critical_value=critical,
        leave_one_out=loo,
        estimated=param.names,
        locked=tuple(sorted(setup.locks.items()))
        + ((("scale", setup.scale_value),) if not setup.scale_free else ()),
        robust=bool(inputs.robust),
        iterations=fit.iterations,
        condition_number=a.condition_number,
        notes=tuple(notes),
        suspects=suspects,
    )


def _leave_one_out_view(inputs: _Inputs, fit: _Fit) -> LeaveOneOut | None:
    d = inputs.docking
    wanted = inputs.leave_one_out
    if wanted is None:
        wanted = int(d.sum()) <= 100
    if not wanted:
        return None
    keep = fit.q > 0
    return _leave_one_out(
        inputs.X[d][keep],
        inputs.Y[d][keep],
        inputs.cov_t[d][keep],
        inputs.cov_s[d][keep],
        (inputs.w_user[d] * fit.q)[keep],
        inputs.setup,
        tuple(inputs.names[k] for k in np.flatnonzero(d)[keep]),
        fit.R,
        fit.t,
        fit.s,
    )


def _snoop(inputs: _Inputs, points: PointTable, q_all, loo, notes) -> tuple:
    """Data snooping over the docking points kept: ``(suspect, suspects)``. When the two
    largest |w| are within :data:`AMBIGUITY_RATIO`, both are named and neither is the
    suspect: switching one off would be a guess."""
    critical = critical_value(inputs.alpha)
    snooped = np.where(inputs.docking & (q_all > 0), np.nan_to_num(points.w_max, nan=0.0), 0.0)
    order = np.argsort(snooped)[::-1]
    first = int(order[0])
    if not snooped[first] > critical:
        return None, ()
    names = inputs.names
    tied = [
        int(k)
        for k in order
        if snooped[k] > critical and snooped[k] >= AMBIGUITY_RATIO * snooped[first]
    ]
    if len(tied) > 1:
        tied_names = tuple(names[k] for k in tied)

        def predicted(name):
            if loo is None or name not in loo.ids:
                return "not computed"
            miss = np.linalg.norm(loo.prediction[loo.ids.index(name)])
            return f"{miss:.1f} mm" if np.isfinite(miss) else "undetermined"

        either = ", ".join(tied_names[:-1]) + " or " + tied_names[-1]
        values = ", ".join(f"{snooped[k]:.2f}" for k in tied)
        misses = "; ".join(f"{name} by {predicted(name)}" for name in tied_names)
        notes.append(
            f"Point {either} fails the w-test (|w| = {values}, within "
            f"{1 - AMBIGUITY_RATIO:.0%} of each other): the data cannot tell which is wrong. "
            f"Left out, each misses its prediction: {misses}. Check them all (IDs, marks, "
            "targets) before switching any off."
        )
        return None, tied_names
    suspect = names[first]
    notes.append(
        f"Point {suspect} fails the w-test (|w| = {snooped[first]:.2f} > "
        f"{critical:.2f} at α = {inputs.alpha:g}): suspected gross error."
    )
    return suspect, (suspect,)


def _global_notes(inputs: _Inputs, redundancy, global_p, variance_factor, R, s) -> list[str]:
    notes = []
    if redundancy == 0:
        notes.append(
            "The docking points determine the transform exactly: nothing checks them. "
            "Add docking or check points."
        )
    elif global_p < inputs.alpha:
        notes.append(
            f"The residuals are larger than the given sigmas allow (σ̂0² = "
            f"{variance_factor:.2f}, p = {global_p:.2g}): sigmas too optimistic, or a gross "
            "error."
        )
    if inputs.setup.scale_free and abs(s - 1.0) > 1e-2:
        notes.append(
            f"The scale differs from 1 by {(s - 1.0) / PPM:.0f} ppm (more than 1 %): check "
            "the units and the point matching."
        )
    if R[2, 2] < 0:
        notes.append(
            "The transform turns the source Z axis downwards: fine for an inverted "
            "transmitter; otherwise check for swapped columns or a left-handed file."
        )
    return notes


def dock(
    source_points: ControlPointSet,
    target_points: ControlPointSet,
    scale: bool | float = True,
    *,
    use: dict[str, str] | None = None,
    **options,
) -> HelmertEstimate:
    """Estimate ``target_from_source`` (e.g. ``site_from_tx``) from two named point sets.

    Points are paired by ID (see :func:`core.docking.control_points.match`, which also pairs IDs
    that differ only in blanks, case or leading zeros); the sets' covariances are used
    unless ``options`` give others. ``use`` maps IDs to "docking", "check" or "off"; other
    common points dock. Points in only one set are listed in the notes. ``options`` are
    those of :func:`estimate`.
    """
    m = match(source_points, target_points)
    if use:
        # Points paired by normalized ID may be named as either set names them.
        aliases = {second: first for first, second in m.renamed}
        use = {aliases.get(str(k), str(k)): v for k, v in use.items()}
        unmatched = sorted(set(map(str, use)) - set(m.ids))
        if unmatched:

            def where(i):
                for points in (source_points, target_points):
                    if i in points:
                        return f"{i} (only in the {points.frame} points)"
                return f"{i} (in neither set)"

            raise InputError(
                f"Unmatched point IDs: {', '.join(where(i) for i in unmatched)}.",
                "Check the point names in both files; a point must be in both to dock or check.",
            )
    minimum = 2 if {"rx", "ry"} <= set(options.get("lock") or {}) else 3
    if len(m.ids) < minimum:
        raise TooFewObservationsError(
            f"Only {len(m.ids)} point ID(s) are common to both sets; docking needs at least "
            f"{minimum}. Only in the {source_points.frame} points: "
            f"{', '.join(m.only_in_first) or 'none'}; only in the {target_points.frame} "
            f"points: {', '.join(m.only_in_second) or 'none'}.",
            "Check that both files name the points the same way.",
        )
    if source_points.covariance is not None:
        options.setdefault("source_covariance", source_points.covariance[m.first_index])
    if target_points.covariance is not None:
        options.setdefault("target_covariance", target_points.covariance[m.second_index])
    result = estimate(m.first, m.second, scale, ids=m.ids, use=use, **options)
    notes = list(result.notes)
    off = tuple(i for i, u in (use or {}).items() if u == "off")
    found = identities.propose(source_points, target_points, scale_free=scale is True, exclude=off)
    notes.extend(p.message for p in found.proposals)
    if m.renamed:
        pairs = ", ".join(f"{a} = {b}" for a, b in m.renamed)
        notes.append(f"Matched by normalized ID: {pairs}.")
    if m.only_in_first:
        notes.append(
            f"Not in the {target_points.frame} points (not used): {', '.join(m.only_in_first)}."
        )
    if m.only_in_second:
        notes.append(
            f"Not in the {source_points.frame} points (not used): {', '.join(m.only_in_second)}."
        )
    return dataclasses.replace(result, notes=tuple(notes))
