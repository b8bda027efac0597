"""The network adjustment: the problem, its parameters, residuals and sparse Jacobian.

Unknowns (001 eq 27): each transmitter's pose ``world_from_tx`` — rotation R = exp([δ]×) R0
(δ a left perturbation in the world frame, rad) and translation t (mm) — optionally some of
its internal parameters q = (φ1, φ2, θoff, Δz), and the receiver positions (mm) that are not
fixed as known points.

Gauge. With distances only (001's scheme) nothing ties the network to the world, so the
gauge is 001's (§II.B): the world origin is T1's origin, its Z axis T1's axis, and its X
axis points towards the projection of T2's origin on T1's XY plane. That fixes T1's
translation and its tilt (T1 keeps one rotation unknown, about Z) and T2's Y coordinate:
six constraints, leaving the 7th freedom — scale — to the distances. With known points
(001's coordinate scheme, or site control) the points are the datum and every pose is free.

Residuals, stacked: one per observed scan angle, one per distance (001 eq 24), three per
known point given with a nonzero sigma (a point with sigma 0 is fixed, not estimated).

* ``form="angle"`` (default, maximum likelihood): (θ_measured − θ_predicted)/σ_θ, distances
  (|p_i − p_j| − d)/σ_d, known points (p − X)/σ_X.
* ``form="paper"``: 001 eqs 28–29 — plane distances e = n(θ)·p_tx + d in mm and distance
  residuals l in mm, unweighted (known points with a sigma enter in mm too).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import sparse
from scipy.spatial.transform import Rotation

from core.errors import InputError
from core.geometry.rotations import rodrigues_with_jacobian, skew
from core.instruments.transmitter import Transmitter, inclination_planes, wrap_angle
from core.network.stations import Station
from core.station.resection import DEFAULT_SIGMA

INTERNAL_NAMES = ("phi1", "phi2", "theta_off", "delta_z")
POSE_NAMES = ("rx", "ry", "rz", "x", "y", "z")

#: Default standard uncertainty of a known distance (mm): a frame measured by a laser tracker.
DEFAULT_DISTANCE_SIGMA = 0.01

# A residual that a trial state cannot evaluate (a receiver beyond a fan) counts this many
# sigmas, so that the optimizer rejects the step instead of failing.
_UNREACHABLE_PENALTY = 1e6


@dataclass(frozen=True)
class DistanceConstraint:
    """A known distance (mm) between receivers ``first`` and ``second`` (0-based indices),
    with its standard uncertainty (mm): a calibration frame or a scale bar (001 eq 24)."""

    first: int
    second: int
    distance: float
    sigma: float = DEFAULT_DISTANCE_SIGMA


@dataclass(frozen=True)
class KnownPoint:
    """Known world coordinates (mm) of a receiver (001's coordinate constraint scheme).

    ``sigma`` (mm, per coordinate): 0 fixes the point; a positive value makes the
    coordinates an observation of that uncertainty (control measured by a total station).
    """

    receiver: int
    coordinates: tuple[float, float, float]
    sigma: float = 0.0


def _internal_selection(internal, count: int) -> tuple[tuple[str, ...], ...]:
    """Normalize ``internal=`` to one tuple of parameter names per transmitter."""

    def one(entry) -> tuple[str, ...]:
        if entry is None or entry is False or entry == "none":
            return ()
        if entry is True or entry == "all":
            return INTERNAL_NAMES
        names = (entry,) if isinstance(entry, str) else tuple(entry)
        unknown = [v for v in names if v not in INTERNAL_NAMES]
        if unknown:
            raise InputError(
                f"Unknown internal parameter(s) {unknown}; choose from {list(INTERNAL_NAMES)}, "
                "'all' or 'none'."
            )
        return tuple(v for v in INTERNAL_NAMES if v in names)

    if internal is None or isinstance(internal, bool | str):
        return (one(internal),) * count
    items = list(internal)
    if items and all(isinstance(v, str) and v not in ("all", "none") for v in items):
        return (one(items),) * count  # the same names for every transmitter
    if len(items) != count:
        raise InputError(
            f"internal= gives {len(items)} entries for {count} transmitters.",
            "Give 'all', 'none', a list of parameter names, or one such entry per transmitter.",
        )
    return tuple(one(entry) for entry in items)


@dataclass(frozen=True, eq=False)
class NetworkProblem:
    """Everything a network calibration is solved from, validated.

    Args:
        transmitters: the S transmitters with their nominal (factory) internal parameters.
        angles: (S, M, 2) scan angles (rad) of M receivers, NaN where unseen — usually the
            capture's averages.
        sigma: a-priori standard deviation of one angle (rad): scalar, (S,) or (S, M, 2).
        distances: known distances between receivers.
        known_points: known receiver coordinates.
        internal: which internal parameters to estimate: "all" (default), "none", a list
            of names from (phi1, phi2, theta_off, delta_z), or one such entry per transmitter.
        receiver_names: M names (default R1, R2, ...).
    """

    transmitters: tuple[Transmitter, ...]
    angles: np.ndarray
    sigma: np.ndarray | float = DEFAULT_SIGMA
    distances: tuple[DistanceConstraint, ...] = ()
    known_points: tuple[KnownPoint, ...] = ()
    internal: object = "all"
    receiver_names: tuple[str, ...] = ()
    gauge: str = field(default="", init=False)
    transmitter_names: tuple[str, ...] = field(default=(), init=False)

    def __post_init__(self) -> None:
        txs = tuple(self.transmitters) if not isinstance(self.transmitters, Transmitter) else ()
        if not txs or not all(isinstance(t, Transmitter) for t in txs):
            raise InputError("A network problem needs a list of Transmitter objects.")
        S = len(txs)
        theta, sig = self._checked_angles(S)
        M = theta.shape[1]
        internal = self._checked_internals(txs)
        distances = tuple(self._check_distance(d, M) for d in self.distances)
        pairs = [frozenset((d.first, d.second)) for d in distances]
        if len(set(pairs)) != len(pairs):
            raise InputError("A distance between the same two receivers is given twice.")
        known = tuple(self._check_known(p, M) for p in self.known_points)
        if len({p.receiver for p in known}) != len(known):
            raise InputError("A receiver is given known coordinates twice.")
        names = (
            tuple(self.receiver_names)
            if self.receiver_names
            else tuple(f"R{m + 1}" for m in range(M))
        )
        if len(names) != M or len(set(names)) != M:
            raise InputError(f"Give {M} unique receiver names.")
        tx_names = tuple(t.name or f"T{k + 1}" for k, t in enumerate(txs))
        if len(set(tx_names)) != S:
            tx_names = tuple(f"T{k + 1}" for k in range(S))
        gauge = "datum" if known else "001"
        if gauge == "001" and S < 2:
            raise InputError(
                "001's gauge is defined by two transmitters (T1's origin and axes, X towards "
                "T2); a single transmitter needs known points.",
                "Add a second transmitter, or give known coordinates of receivers.",
            )
        theta.flags.writeable = False
        sig.flags.writeable = False
        for name, value in (
            ("transmitters", txs),
            ("angles", theta),
            ("sigma", sig),
            ("distances", distances),
            ("known_points", known),
            ("internal", internal),
            ("receiver_names", names),
            ("gauge", gauge),
            ("transmitter_names", tx_names),
        ):
            object.__setattr__(self, name, value)

    def _checked_angles(self, S: int) -> tuple[np.ndarray, np.ndarray]:
        """The angles (S, M, 2) and their sigmas broadcast to them, checked."""
        try:
            theta = np.array(self.angles, dtype=float)
            sig = np.asarray(self.sigma, dtype=float)
        except (TypeError, ValueError):
            raise InputError(
                "Scan angles and sigmas must be numbers (NaN where a receiver was not seen).",
                "Check the capture or the file the angles came from.",
            ) from None
        if theta.ndim != 3 or theta.shape[0] != S or theta.shape[2] != 2 or theta.shape[1] < 1:
            raise InputError(
                f"Angles must have shape ({S}, receivers, 2) — one (θ1, θ2) pair per "
                f"transmitter and receiver; got {theta.shape}."
            )
        if np.any(np.isinf(theta)):
            raise InputError(
                "Scan angles contain infinity.", "Check the capture for corrupt events."
            )
        if sig.ndim == 1 and sig.size == S:
            sig = sig[:, None, None]
        try:
            sig = np.broadcast_to(sig, theta.shape).copy()
        except ValueError:
            raise InputError(
                f"Angle sigmas of shape {np.shape(self.sigma)} do not fit angles {theta.shape}."
            ) from None
        observed = np.isfinite(theta)
        if np.any(~np.isfinite(sig[observed])) or np.any(sig[observed] <= 0):
            raise InputError("Angle sigmas must be positive and finite.")
        return theta, sig

    def _checked_internals(self, txs) -> tuple:
        """Which internal parameters each transmitter calibrates; 001's form must exist."""
        S = len(txs)
        internal = _internal_selection(self.internal, S)
        for k, (tx, names) in enumerate(zip(txs, internal, strict=True)):
            if names:
                try:
                    tx.to_inclinations()
                except InputError as error:
                    raise InputError(
                        f"Transmitter {k + 1}'s internal parameters cannot be calibrated in 001's "
                        f"form: {error.message}",
                        "Re-express it with Transmitter.canonical(), or calibrate with "
                        "internal='none'.",
                    ) from None
        return internal

    @staticmethod
    def _check_distance(d, M) -> DistanceConstraint:
        if not isinstance(d, DistanceConstraint):
            try:
                d = DistanceConstraint(*d)
            except (TypeError, ValueError):
                raise InputError(
                    f"A distance must be (first, second, mm[, sigma]); got {d!r}."
                ) from None
        try:
            i, j = int(d.first), int(d.second)
            d = DistanceConstraint(i, j, float(d.distance), float(d.sigma))
        except (TypeError, ValueError):
            raise InputError(
                f"A distance must be (first, second, mm[, sigma]); got {d!r}."
            ) from None
        if not (0 <= i < M and 0 <= j < M) or i == j:
            raise InputError(
                f"Distance between receivers {d.first} and {d.second}: indices must be two "
                f"different receivers in 0..{M - 1}."
            )
        if not (np.isfinite(d.distance) and d.distance > 0):
            raise InputError(f"Distance {i}–{j} must be a positive length in mm; got {d.distance}.")
        if not (np.isfinite(d.sigma) and d.sigma > 0):
            raise InputError(f"The sigma of distance {i}–{j} must be positive (mm).")
        return DistanceConstraint(i, j, float(d.distance), float(d.sigma))

    @staticmethod
    def _check_known(p, M) -> KnownPoint:
        if not isinstance(p, KnownPoint):
            try:
                p = KnownPoint(*p)
            except (TypeError, ValueError):
                raise InputError(
                    f"A known point must be (receiver, (x, y, z)[, sigma]); got {p!r}."
                ) from None
        try:
            xyz = np.asarray(p.coordinates, dtype=float).reshape(-1)
            p = KnownPoint(int(p.receiver), p.coordinates, float(p.sigma))
        except (TypeError, ValueError):
            raise InputError(
                f"A known point must be (receiver, (x, y, z)[, sigma]); got {p!r}."
            ) from None
        if not 0 <= int(p.receiver) < M:
            raise InputError(f"Known point: receiver index {p.receiver} is not in 0..{M - 1}.")
        if xyz.shape != (3,) or not np.all(np.isfinite(xyz)):
            raise InputError(f"Known point {p.receiver}: coordinates must be three finite numbers.")
        if not (np.isfinite(p.sigma) and p.sigma >= 0):
            raise InputError(f"Known point {p.receiver}: sigma must be ≥ 0 mm (0 fixes it).")
        return KnownPoint(int(p.receiver), tuple(float(v) for v in xyz), float(p.sigma))

    @property
    def observed(self) -> np.ndarray:
        return np.isfinite(self.angles)

    @property
    def fixed_receivers(self) -> np.ndarray:
        """(M,) True for receivers whose coordinates are fixed (known, sigma 0)."""
        fixed = np.zeros(self.angles.shape[1], dtype=bool)
        for p in self.known_points:
            fixed[p.receiver] = p.sigma == 0
        return fixed


# ---------------------------------------------------------------------------- state
@dataclass(frozen=True, eq=False)
class NetworkState:
    """A full set of parameter values: poses ``world_from_tx``, internals, receivers."""

    rotations: np.ndarray  # (S, 3, 3)
    translations: np.ndarray  # (S, 3) mm
    internals: np.ndarray  # (S, 4): φ1, φ2, θoff (rad), Δz (mm); NaN for non-canonical
    receivers: np.ndarray  # (M, 3) mm

    def transmitter(self, problem: NetworkProblem, k: int) -> Transmitter:
        """Transmitter k with these internal parameters (the nominal one if none estimated)."""
        nominal = problem.transmitters[k]
        if not problem.internal[k]:
            return nominal
        return Transmitter.from_inclinations(
            *self.internals[k],
            rotation_sign=nominal.rotation_sign,
            max_elevation=nominal.max_elevation,
            name=nominal.name,
        )

    def stations(self, problem: NetworkProblem) -> tuple[Station, ...]:
        return tuple(
            Station(self.transmitter(problem, k), self.rotations[k], self.translations[k])
            for k in range(len(problem.transmitters))
        )


def nominal_internals(problem: NetworkProblem) -> np.ndarray:
    out = np.full((len(problem.transmitters), 4), np.nan)
    for k, tx in enumerate(problem.transmitters):
        # A non-canonical transmitter with fixed internals has no 001 form; its planes are
        # used as given and its internals stay NaN.
        with contextlib.suppress(InputError):
            out[k] = tx.to_inclinations()
    return out


# ---------------------------------------------------------------------------- layout
@dataclass(frozen=True, eq=False)
class Layout:
    """Which parameters are free and where they sit in the parameter vector.

    ``pose_columns`` (S, 6) over (δx, δy, δz, x, y, z), ``internal_columns`` (S, 4),
    ``receiver_columns`` (M, 3): column index, or −1 where the value is fixed.
    """

    pose_columns: np.ndarray
    internal_columns: np.ndarray
    receiver_columns: np.ndarray
    names: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.names)

    @classmethod
    def of(cls, problem: NetworkProblem) -> Layout:
        S, M = problem.angles.shape[:2]
        pose_free = np.ones((S, 6), dtype=bool)
        if problem.gauge == "001":
            pose_free[0] = [False, False, True, False, False, False]  # T1: turn about Z only
            pose_free[1, 4] = False  # T2 on the world XZ plane
        internal_free = np.array(
            [[name in problem.internal[k] for name in INTERNAL_NAMES] for k in range(S)],
            dtype=bool,
        ).reshape(S, 4)
        receiver_free = ~problem.fixed_receivers
        names: list[str] = []
        pose_columns = np.full((S, 6), -1)
        internal_columns = np.full((S, 4), -1)
        receiver_columns = np.full((M, 3), -1)
        for k, tx_name in enumerate(problem.transmitter_names):
            for i in np.flatnonzero(pose_free[k]):
                pose_columns[k, i] = len(names)
                names.append(f"{tx_name}.{POSE_NAMES[i]}")
            for i in np.flatnonzero(internal_free[k]):
                internal_columns[k, i] = len(names)
                names.append(f"{tx_name}.{INTERNAL_NAMES[i]}")
        for m, r_name in enumerate(problem.receiver_names):
            if receiver_free[m]:
                for i, axis in enumerate("xyz"):
                    receiver_columns[m, i] = len(names)
                    names.append(f"{r_name}.{axis}")
        return cls(pose_columns, internal_columns, receiver_columns, tuple(names))


class _SparseBuilder:
    """Collects Jacobian blocks (rows (n,), columns (n, c) with −1 = fixed, values)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def add(self, rows, cols, vals) -> None:
        keep = cols >= 0
        self.rows.append(np.broadcast_to(rows[:, None], cols.shape)[keep])
        self.cols.append(cols[keep])
        self.vals.append(vals[keep])

    def matrix(self, shape) -> sparse.csr_matrix:
        if not self.rows:
            return sparse.csr_matrix(shape)
        return sparse.csr_matrix(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=shape,
        )


# ---------------------------------------------------------------------------- the model
class NetworkModel:
    """Residuals and Jacobian of a problem around an anchor state.

    The parameter vector x holds increments: rotations δ (R = exp([δ]×) R0), translations,
    internals and receivers as anchor + x. x = 0 is the anchor itself, so after a solve
    :meth:`reanchor` gives a model whose rotation columns are left perturbations at the
    solution — the form the covariance is reported in.
    """

    def __init__(
        self,
        problem: NetworkProblem,
        anchor: NetworkState,
        form: Literal["angle", "paper"] = "angle",
    ) -> None:
        if form not in ("angle", "paper"):
            raise InputError(f"Unknown residual form {form!r}; use 'angle' or 'paper'.")
        self.problem = problem
        self.anchor = anchor
        self.form = form
        self.layout = Layout.of(problem)
        S = problem.angles.shape[0]
        observed = problem.observed
        self._obs = [np.argwhere(observed[k]) for k in range(S)]  # (n_k, 2): receiver, plane
        counts = [len(o) for o in self._obs]
        self._row0 = np.concatenate([[0], np.cumsum(counts)])
        self.n_angles = int(self._row0[-1])
        self.n_distances = len(problem.distances)
        self._weighted_known = [p for p in problem.known_points if p.sigma > 0]
        self.n_residuals = self.n_angles + self.n_distances + 3 * len(self._weighted_known)
        self._pairs = np.array([[d.first, d.second] for d in problem.distances], dtype=int).reshape(
            -1, 2
        )
        self._lengths = np.array([d.distance for d in problem.distances])
        self._length_sigma = np.array([d.sigma for d in problem.distances])
        self._cache_key: bytes | None = None
        self._cache = None

    def angle_rows(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Receivers (n,), planes (n,) and residual rows (n,) of transmitter k's angles."""
        obs = self._obs[k]
        return obs[:, 0], obs[:, 1], np.arange(self._row0[k], self._row0[k + 1])

    def locate_row(self, row: int) -> tuple[int, int, int]:
        """(transmitter, receiver, plane) of an angle residual row."""
        k = int(np.searchsorted(self._row0, row, side="right") - 1)
        m, j = self._obs[k][row - self._row0[k]]
        return k, int(m), int(j)

    # ------------------------------------------------------------------ state
    def state(self, x: np.ndarray) -> tuple[NetworkState, np.ndarray]:
        """The state at x and each transmitter's left Jacobian J_l(δ) (S, 3, 3)."""
        L, a = self.layout, self.anchor
        S = len(a.rotations)

        def take(columns, base):
            values = base.copy()
            free = columns >= 0
            values[free] = base[free] + x[columns[free]]
            return values

        pose = take(L.pose_columns, np.concatenate([np.zeros((S, 3)), a.translations], axis=1))
        rotations = np.empty((S, 3, 3))
        left = np.empty((S, 3, 3))
        for k in range(S):
            R, J_l = rodrigues_with_jacobian(pose[k, :3])
            rotations[k] = R @ a.rotations[k]
            left[k] = J_l
        state = NetworkState(
            rotations,
            pose[:, 3:],
            take(L.internal_columns, a.internals),
            take(L.receiver_columns, a.receivers),
        )
        return state, left

    def reanchor(self, x: np.ndarray) -> NetworkModel:
        return NetworkModel(self.problem, self.state(x)[0], self.form)

    def vector(self, state: NetworkState) -> np.ndarray:
        """Parameter vector x of a state near the anchor (rotations as rotation vectors)."""
        L, a = self.layout, self.anchor
        x = np.zeros(L.size)
        delta = Rotation.from_matrix(state.rotations @ np.swapaxes(a.rotations, 1, 2)).as_rotvec()
        pose = np.concatenate([delta, state.translations - a.translations], axis=1)
        for columns, values in (
            (L.pose_columns, pose),
            (L.internal_columns, state.internals - a.internals),
            (L.receiver_columns, state.receivers - a.receivers),
        ):
            free = columns >= 0
            x[columns[free]] = values[free]
        return x

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, x: np.ndarray):
        """(residuals (n,), Jacobian (n, P) CSR) at x; cached on x."""
        key = x.tobytes()
        if key == self._cache_key:
            return self._cache
        problem, L = self.problem, self.layout
        state, left = self.state(x)
        r = np.empty(self.n_residuals)
        jac = _SparseBuilder()
        P = state.receivers
        for k in range(len(problem.transmitters)):
            obs = self._obs[k]
            if not len(obs):
                continue
            m, j = obs[:, 0], obs[:, 1]
            rows = np.arange(self._row0[k], self._row0[k + 1])
            tx = state.transmitter(problem, k)
            R, t = state.rotations[k], state.translations[k]
            p_world = P[m]
            p_tx = (p_world - t) @ R
            theta = problem.angles[k, m, j]
            if self.form == "angle":
                inv_sigma = 1.0 / problem.sigma[k, m, j]
                predicted, dtheta_dtx = tx.angle_jacobian(p_tx)
                value = predicted[np.arange(len(m)), j]
                d_tx = dtheta_dtx[np.arange(len(m)), j]
                residual = wrap_angle(theta - value) * inv_sigma
                sign = -inv_sigma[:, None]  # r = (θ − θ̂)/σ
                d_q = None
                if problem.internal[k]:
                    _, dq = tx.inclination_jacobian(p_tx)
                    d_q = dq[np.arange(len(m)), j]
            else:
                n_theta = tx.normals_at(np.stack([theta, theta], axis=1))[np.arange(len(m)), j]
                residual = np.einsum("ni,ni->n", n_theta, p_tx) + tx.offsets[j]
                d_tx = n_theta
                sign = np.ones((len(m), 1))
                d_q = None
                if problem.internal[k]:
                    angles2 = np.stack([theta, theta], axis=1)
                    d_q = tx.inclination_plane_jacobian(p_tx, angles2)[np.arange(len(m)), j]
            bad = ~np.isfinite(residual)
            residual[bad] = _UNREACHABLE_PENALTY
            d_world = d_tx @ R.T  # ∂/∂p_world
            d_world[bad] = 0.0
            d_rot = np.einsum("ni,nij->nj", d_world, skew(p_world - t)) @ left[k]
            jac.add(rows, L.receiver_columns[m], sign * d_world)
            jac.add(rows, np.broadcast_to(L.pose_columns[k, :3], (len(m), 3)), sign * d_rot)
            jac.add(rows, np.broadcast_to(L.pose_columns[k, 3:], (len(m), 3)), -sign * d_world)
            if d_q is not None:
                d_q = np.where(bad[:, None], 0.0, d_q)
                jac.add(rows, np.broadcast_to(L.internal_columns[k], (len(m), 4)), sign * d_q)
            r[rows] = residual
        row = self.n_angles
        if self.n_distances:
            i, j = self._pairs[:, 0], self._pairs[:, 1]
            diff = P[i] - P[j]
            length = np.linalg.norm(diff, axis=1)
            unit = diff / np.maximum(length, 1e-300)[:, None]
            scale = 1.0 / self._length_sigma if self.form == "angle" else np.ones(len(i))
            rows = np.arange(row, row + len(i))
            r[rows] = (length - self._lengths) * scale
            jac.add(rows, L.receiver_columns[i], unit * scale[:, None])
            jac.add(rows, L.receiver_columns[j], -unit * scale[:, None])
            row += len(i)
        for p in self._weighted_known:
            rows = np.arange(row, row + 3)
            scale = 1.0 / p.sigma if self.form == "angle" else 1.0
            r[rows] = (P[p.receiver] - np.array(p.coordinates)) * scale
            jac.add(rows, L.receiver_columns[p.receiver][:, None], np.full((3, 1), scale))
            row += 3
        J = jac.matrix((self.n_residuals, L.size))
        self._cache_key = key
        self._cache = (r, J)
        return self._cache

    def residuals(self, x):
        return self.evaluate(x)[0]

    def jacobian(self, x):
        return self.evaluate(x)[1]

    def jacobian_dense(self, x):
        return self.evaluate(x)[1].toarray()

    # ------------------------------------------------------------------ swarm evaluation
    def paper_residuals_batch(self, X: np.ndarray) -> np.ndarray:
        """001's residuals (eq 28: plane distances and distance errors, mm) for a swarm of
        parameter vectors X (n, P) at once — what the PSO evaluates every generation."""
        problem, L, a = self.problem, self.layout, self.anchor
        X = np.atleast_2d(X)
        n = len(X)
        S = len(problem.transmitters)

        def take(columns, base):
            values = np.broadcast_to(base, (n, *base.shape)).copy()
            free = columns >= 0
            values[:, free] = base[free] + X[:, columns[free]]
            return values

        pose = take(L.pose_columns, np.concatenate([np.zeros((S, 3)), a.translations], axis=1))
        internals = take(L.internal_columns, a.internals)
        P = take(L.receiver_columns, a.receivers)  # (n, M, 3)
        turn = Rotation.from_rotvec(pose[:, :, :3].reshape(-1, 3)).as_matrix().reshape(n, S, 3, 3)
        R = turn @ a.rotations  # (n, S, 3, 3)
        out = np.empty((n, self.n_residuals))
        for k in range(S):
            obs = self._obs[k]
            if not len(obs):
                continue
            m, j = obs[:, 0], obs[:, 1]
            nominal = problem.transmitters[k]
            if problem.internal[k]:
                normals, offsets = inclination_planes(*internals[:, k].T)  # (n, 2, 3), (n, 2)
            else:
                normals = np.broadcast_to(nominal.normals, (n, 2, 3))
                offsets = np.broadcast_to(nominal.offsets, (n, 2))
            theta = problem.angles[k, m, j]
            c, s = np.cos(theta), nominal.rotation_sign * np.sin(theta)
            base = normals[:, j]  # (n, obs, 3) strobe normals of each observation's plane
            n_theta = np.stack(
                [
                    base[..., 0] * c - base[..., 1] * s,
                    base[..., 0] * s + base[..., 1] * c,
                    base[..., 2],
                ],
                axis=-1,
            )
            p_tx = np.einsum("nmi,nij->nmj", P[:, m] - pose[:, None, k, 3:], R[:, k])
            out[:, self._row0[k] : self._row0[k + 1]] = (
                np.einsum("nmi,nmi->nm", n_theta, p_tx) + offsets[:, j]
            )
        row = self.n_angles
        if self.n_distances:
            i, j = self._pairs[:, 0], self._pairs[:, 1]
            out[:, row : row + len(i)] = np.linalg.norm(P[:, i] - P[:, j], axis=2) - self._lengths
            row += len(i)
        for p in self._weighted_known:
            out[:, row : row + 3] = P[:, p.receiver] - np.array(p.coordinates)
            row += 3
        return out
