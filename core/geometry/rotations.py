"""Rotation helpers shared by the solvers: SO(3) tangent-space calculus and closed-form fits.

Conventions: a rotation acts on column vectors, ``p_to = R @ p_from``. Perturbations are
applied on the left, ``R(δ) = exp([δ]×) R``, so a 3-vector δ is a small rotation expressed in
the *target* frame. Rotation vectors and matrices are converted with
:class:`scipy.spatial.transform.Rotation`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack
from scipy.spatial.transform import Rotation

from core.errors import GeometryError

# The generators [e_x]×, [e_y]×, [e_z]× of so(3), flattened to rows of a (3, 9) matrix.
_GENERATORS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]×`` of vectors ``v`` (..., 3) → (..., 3, 3).

    ``[v]× = Σ_k v_k [e_k]×`` is linear in v: one matrix product with the generators, which
    on the solvers' small arrays costs a fraction of filling in six entries one by one.
    """
    v = np.asarray(v, dtype=float)
    return (v @ _GENERATORS).reshape(*v.shape[:-1], 3, 3)


def left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3), ``J_l(v)``, for rotation vectors (..., 3) → (..., 3, 3).

    ``exp([v + ε]×) ≈ exp([J_l(v) ε]×) exp([v]×)`` to first order in ε, which is what turns a
    derivative with respect to rotation-vector components into one with respect to a left
    perturbation of the rotation.
    """
    v = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(v, axis=-1)[..., None, None]
    K = skew(v)
    K2 = K @ K
    small = angle < 1e-5
    safe = np.where(small, 1.0, angle)
    # Series to O(θ^4) below 1e-5 rad keeps full double precision there.
    a = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0 - angle**2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + a * K + b * K2


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """Nearest proper rotation (Frobenius norm) to matrices ``M`` (..., 3, 3), via the SVD.

    Where the nearest orthogonal matrix is a reflection, the weakest axis is flipped.
    """
    M = np.asarray(M, dtype=float)
    if M.ndim == 2:  # the solvers' case: LAPACK directly, without numpy's wrapper
        U, _, Vt, info = lapack.dgesdd(M)
        if info != 0:
            raise np.linalg.LinAlgError("SVD did not converge")
        R = U @ Vt
        if det3(R) < 0:
            U[:, 2] *= -1.0
            R = U @ Vt
        return R
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if np.any(flip):
        U = U.copy()
        U[..., :, 2] *= np.where(flip, -1.0, 1.0)[..., None]
        R = U @ Vt
    return R


def det3(M: np.ndarray) -> float:
    """Determinant of one 3 × 3 matrix, written out (a fraction of ``np.linalg.det``'s cost
    in the solvers' inner loops)."""
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of one rotation vector (3,), written out with scalar ``math``: the
    solvers call it in their inner loop, where :class:`Rotation`'s per-call overhead would
    dominate."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-16:
        return _identity_plus(1.0, 0.5, x, y, z, theta2)
    angle = math.sqrt(theta2)
    sin_a, cos_a = math.sin(angle) / angle, (1.0 - math.cos(angle)) / theta2
    return _identity_plus(sin_a, cos_a, x, y, z, theta2)


def _identity_plus(a: float, b: float, x: float, y: float, z: float, theta2: float) -> np.ndarray:
    """``I + a [v]× + b [v]×²`` for v = (x, y, z), |v|² = theta2, entry by entry.

    Every closed form on SO(3) here has this shape. With ``[v]×² = v vᵀ − |v|² I`` it is nine
    scalar expressions and one small array, 0.3–0.45 of the time of building [v]× and
    combining matrices; the solvers call it in their inner loops.
    """
    d = 1.0 - b * theta2
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = b * x * y, b * x * z, b * y * z
    return np.array(
        [
            d + b * x * x, bxy - az, bxz + ay,
            bxy + az, d + b * y * y, byz - ax,
            bxz - ay, byz + ax, d + b * z * z,
        ]
    ).reshape(3, 3)  # fmt: skip


def rodrigues_with_jacobian(rotvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rodrigues` and :func:`left_jacobian` of one vector. Scalar ``math`` keeps this
    cheap: the solvers call it once per evaluation."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-10:
        sin_a, cos_a = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
        jac_b = 1.0 / 6.0 - theta2 / 120.0
    else:
        angle = math.sqrt(theta2)
        sin_a = math.sin(angle) / angle
        cos_a = (1.0 - math.cos(angle)) / theta2
        jac_b = (angle - math.sin(angle)) / (theta2 * angle)
    return (
        _identity_plus(sin_a, cos_a, x, y, z, theta2),
        _identity_plus(cos_a, jac_b, x, y, z, theta2),
    )


def inverse_left_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """Closed-form ``J_l(v)⁻¹ = I − ½[v]× + (1/θ² − (1 + cos θ)/(2 θ sin θ)) [v]×²``."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-10:
        c = 1.0 / 12.0 + theta2 / 720.0
    else:
        angle = math.sqrt(theta2)
        c = 1.0 / theta2 - (1.0 + math.cos(angle)) / (2.0 * angle * math.sin(angle))
    return _identity_plus(-0.5, c, x, y, z, theta2)


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(R).as_rotvec()


def matrix_from_rotvec(v: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(v).as_matrix()


def fit_similarity(
    source: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    with_scale: bool = True,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Closed-form least-squares ``target ≈ s R source + t`` (Umeyama 1991), no reflections.

    Centroid-reduced and weighted; ``with_scale=False`` gives the rigid (Kabsch/Horn) fit.
    Returns ``(R, t, s)``. Raises :class:`GeometryError` when the source points are
    coincident or collinear, since the rotation about their line is then undetermined.
    """
    X = np.asarray(source, dtype=float)
    Y = np.asarray(target, dtype=float)
    w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mx = w @ X
    my = w @ Y
    Xc = X - mx
    Yc = Y - my
    cov = (Yc * w[:, None]).T @ Xc
    U, S, Vt = np.linalg.svd(cov)
    spread = np.linalg.svd(Xc * np.sqrt(w)[:, None], compute_uv=False)
    if spread[0] == 0.0 or spread[1] / spread[0] < 1e-9:
        raise GeometryError(
            "The points are coincident or lie on one line, so the rotation about that line "
            "cannot be determined.",
            "Use at least three points that span a triangle.",
        )
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0
    R = U @ D @ Vt
    var_x = float(np.sum(w * np.sum(Xc**2, axis=1)))
    s = float(np.trace(np.diag(S) @ D) / var_x) if with_scale else 1.0
    t = my - s * R @ mx
    return R, t, s
