"""Network calibration: transmitter poses, internal parameters and receivers from sweeps.

:func:`calibrate_network` runs, in order:

1. the counting rule (:mod:`core.network.determinacy`) — refuses a set-up that cannot be
   determined, saying what to add;
2. the initial estimate (:mod:`core.network.initial`) — no user guess;
3. the rank of the Jacobian at that estimate — refuses what counting cannot see;
4. the adjustment: ``algorithm="lm"`` — :func:`scipy.optimize.least_squares` with the
   analytic Jacobian, sparse (trust-region reflective with LSMR, for large networks) or
   dense (MINPACK's Levenberg–Marquardt);
   ``algorithm="pso"`` — 001's particle swarm on its max-abs criterion (eq 33) in a box
   around the initial estimate;
5. the result: every parameter with its covariance, residuals, the a-posteriori variance
   factor, w-tests, iterations, and a per-receiver positioning check.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import optimize
from scipy.spatial.transform import Rotation

from core.errors import ConvergenceError, GeometryError, InputError, TooFewObservationsError
from core.network.determinacy import Determinacy, assess
from core.network.initial import initial_estimate
from core.network.intersection import intersect
from core.network.model import (
    INTERNAL_NAMES,
    POSE_NAMES,
    NetworkModel,
    NetworkProblem,
    NetworkState,
)
from core.network.pso import SwarmSettings, particle_swarm
from core.network.stations import Station
from core.station.resection import DEFAULT_SIGMA
from core.stats.diagnostics import SolveDiagnostics, alpha_of, chi2_tail
from core.stats.snooping import critical_value

#: Two-sided significance level of the w-test on the calibration residuals.
W_TEST_ALPHA = 0.001

#: Up to this many unknowns ``jacobian="auto"`` solves with the dense Jacobian: there MINPACK's
#: exact Levenberg–Marquardt steps beat LSMR's iterations (measured: bench/bench_network.py).
DENSE_UP_TO = 300

#: Default half-widths of the PSO search box around the initial estimate, per kind of
#: parameter: rotation (rad), translation (mm), φ1/φ2/θoff (rad), Δz (mm), receiver (mm).
DEFAULT_SEARCH_BOX = {
    "rotation": 1e-3,
    "translation": 10.0,
    "angle": 1e-3,
    "delta_z": 1.0,
    "receiver": 10.0,
}


class UnderdeterminedNetworkError(TooFewObservationsError, GeometryError):
    """The set-up cannot determine the calibration; ``determinacy`` says why and what to add."""

    def __init__(self, determinacy: Determinacy):
        super().__init__(determinacy.message, determinacy.hint)
        self.determinacy = determinacy


@dataclass(frozen=True, eq=False)
class PositioningCheck:
    """Each calibration receiver positioned again from its own angles with the calibrated
    stations (:func:`core.network.intersect`, ML), as a crew will position points later.

    Attributes:
        points: (M, 3) intersected positions, mm (NaN where fewer than two stations see it).
        differences: (M, 3) intersected minus adjusted position, mm.
        std: (M, 3) standard deviations of the intersected positions, mm.
        known_differences: (M, 3) intersected minus known coordinates (NaN if not known).
    """

    points: np.ndarray
    differences: np.ndarray
    std: np.ndarray
    known_differences: np.ndarray

    @property
    def rms(self) -> float:
        """RMS of the 3-D differences from the adjusted positions, mm."""
        d = np.linalg.norm(self.differences, axis=1)
        return float(np.sqrt(np.nanmean(d**2)))


@dataclass(frozen=True, eq=False)
class NetworkCalibration:
    """The calibrated network with its uncertainty and diagnostics.

    The covariance is that of the maximum-likelihood (angle-domain) adjustment linearized at
    the returned parameters. For ``form="paper"`` or ``algorithm="pso"`` the estimator used
    is less efficient than that, so the covariance is then a lower bound on its scatter.

    Attributes:
        stations: calibrated stations (transmitters with calibrated internals, poses
            ``world_from_tx``).
        receivers: (M, 3) adjusted receiver positions in the world frame, mm.
        internals: (S, 4) φ1, φ2, θoff (rad), Δz (mm) of each transmitter.
        parameter_names: names of the estimated parameters, in covariance order.
        covariance: (P, P) over them — rotations as left perturbations in the world frame
            (rad), translations and receivers in mm, internals in rad / mm — scaled by the
            variance factor unless asked not to.
        covariance_apriori: the same from the given sigmas alone.
        station_covariances: (S, 6, 6) pose covariances (rotation, translation); zero rows
            and columns for what the gauge fixes.
        internal_covariances: (S, 4, 4); zero for internals not estimated.
        receiver_covariances: (M, 3, 3); zero for fixed points.
        residuals: (S, M, 2) angle residuals θ_measured − θ_predicted, rad (NaN unobserved).
        residuals_mm: (S, M, 2) point-to-plane distances, mm (001 eq 28's e).
        normalized_residuals: (S, M, 2) Baarda w-statistics of the angles.
        distance_residuals: (D,) adjusted minus known distance, mm.
        known_point_residuals: (K, 3) adjusted minus known coordinates, mm.
        suspect: (transmitter, receiver, plane) of the largest |w| if it exceeds
            ``critical_value``, else None.
        variance_factor: a-posteriori σ̂0² of the angle-domain adjustment.
        redundancy: equations minus unknowns.
        iterations: Jacobian evaluations (LM) or generations (PSO); evaluations: residual
            evaluations (particles × generations for PSO).
        algorithm, form, jacobian, gauge, initial_method: how it was solved.
        cost: final objective of the algorithm used (½ Σ r² for LM; max |e| for PSO).
        determinacy: the check made before solving.
        check: the per-receiver positioning check.
        notes: remarks for the report.
    """

    stations: tuple[Station, ...]
    receivers: np.ndarray
    internals: np.ndarray
    parameter_names: tuple[str, ...]
    covariance: np.ndarray
    covariance_apriori: np.ndarray
    station_covariances: np.ndarray
    internal_covariances: np.ndarray
    receiver_covariances: np.ndarray
    residuals: np.ndarray
    residuals_mm: np.ndarray
    normalized_residuals: np.ndarray
    distance_residuals: np.ndarray
    known_point_residuals: np.ndarray
    suspect: tuple[int, int, int] | None
    critical_value: float
    variance_factor: float
    redundancy: int
    iterations: int
    evaluations: int
    algorithm: str
    form: str
    jacobian: str
    gauge: str
    initial_method: str
    cost: float
    determinacy: Determinacy
    check: PositioningCheck
    transmitter_names: tuple[str, ...]
    receiver_names: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    @property
    def attitudes(self) -> np.ndarray:
        """(S, 3) attitude of each station as x-y-z Euler angles, rad (001 Table II)."""
        return Rotation.from_matrix(np.stack([s.rotation for s in self.stations])).as_euler("xyz")

    @property
    def diagnostics(self) -> SolveDiagnostics:
        """LM either converges or raises :class:`ConvergenceError`; a swarm runs its
        generations. The global test's level is that of the stored w-test threshold."""
        chi2 = self.variance_factor * self.redundancy
        return SolveDiagnostics(
            True,
            self.iterations,
            self.variance_factor,
            self.redundancy,
            chi2_tail(chi2, self.redundancy),
            alpha_of(self.critical_value),
            self.notes,
        )

    def summary(self) -> str:
        """One line for logs."""
        return (
            f"network of {len(self.stations)} transmitters and {len(self.receivers)} receivers "
            f"({self.algorithm}); {self.diagnostics.summary()}"
        )

    @property
    def receiver_std(self) -> np.ndarray:
        return np.sqrt(np.einsum("mii->mi", self.receiver_covariances))

    def parameters(self) -> list[tuple[str, float, float, str]]:
        """(name, value, standard deviation, unit) of every estimated parameter, for reports.
        Rotations are reported as the station's x-y-z Euler angles; their standard
        deviations are those of the left perturbations, which equal the Euler angles' to
        first order for the small tilts of a levelled transmitter."""
        rows = []
        for name, s in zip(self.parameter_names, self.std, strict=True):
            owner, what = name.split(".")
            if owner in self.transmitter_names:
                k = self.transmitter_names.index(owner)
                if what in INTERNAL_NAMES:
                    i = INTERNAL_NAMES.index(what)
                    value, unit = self.internals[k, i], "mm" if what == "delta_z" else "rad"
                elif what in POSE_NAMES[:3]:
                    value, unit = self.attitudes[k, POSE_NAMES.index(what)], "rad"
                else:
                    value, unit = self.stations[k].translation[POSE_NAMES.index(what) - 3], "mm"
            else:
                value, unit = (
                    self.receivers[self.receiver_names.index(owner), "xyz".index(what)],
                    "mm",
                )
            rows.append((name, float(value), float(s), unit))
        return rows


def network_problem(
    transmitters,
    angles,
    *,
    sigma=DEFAULT_SIGMA,
    distances=(),
    known_points=(),
    internal="all",
    receiver_names=(),
) -> NetworkProblem:
    """Build and validate a :class:`NetworkProblem`; distances may be (i, j, mm[, sigma])
    tuples and known points (receiver, (x, y, z)[, sigma]) tuples."""
    return NetworkProblem(
        tuple(transmitters),
        angles,
        sigma,
        tuple(distances),
        tuple(known_points),
        internal,
        tuple(receiver_names),
    )


def _box(model: NetworkModel, box: dict) -> np.ndarray:
    """Half-widths (P,) of the PSO search box for the model's parameters."""
    widths = dict(DEFAULT_SEARCH_BOX, **(box or {}))
    unknown = set(widths) - set(DEFAULT_SEARCH_BOX)
    if unknown:
        raise InputError(
            f"Unknown search-box entries {sorted(unknown)}; use {sorted(DEFAULT_SEARCH_BOX)}."
        )
    half = np.empty(model.layout.size)
    for c, name in enumerate(model.layout.names):
        what = name.split(".")[-1]
        if what in ("rx", "ry", "rz"):
            half[c] = widths["rotation"]
        elif what in ("x", "y", "z") and name.rsplit(".", 1)[0] in model.problem.transmitter_names:
            half[c] = widths["translation"]
        elif what in ("phi1", "phi2", "theta_off"):
            half[c] = widths["angle"]
        elif what == "delta_z":
            half[c] = widths["delta_z"]
        else:
            half[c] = widths["receiver"]
    return half


def calibrate_network(
    problem: NetworkProblem,
    *,
    algorithm: Literal["lm", "pso"] = "lm",
    form: Literal["angle", "paper"] = "angle",
    jacobian: Literal["auto", "sparse", "dense"] = "auto",
    initial: NetworkState | None = None,
    scale_by_variance_factor: bool = True,
    allow_weak: bool = False,
    max_evaluations: int = 200,
    swarm: SwarmSettings | None = None,
    search_box: dict | None = None,
    rng: np.random.Generator | int | None = 0,
    progress: Callable[[float, str], None] | None = None,
) -> NetworkCalibration:
    """Calibrate a network: poses, selected internal parameters and receiver positions.

    Parameters
    ----------
    problem : NetworkProblem
        From :func:`network_problem`.
    algorithm : {"lm", "pso"}
        Least squares, or 001's particle swarm (eqs 33–36).
    form : {"angle", "paper"}
        Residuals for "lm": "angle" (maximum likelihood, default) or "paper" (001's
        unweighted plane and distance residuals, eqs 28–29). PSO always uses 001's.
    jacobian : {"auto", "sparse", "dense"}
        For "lm", the analytic Jacobian as a sparse matrix (trust-region reflective with
        LSMR, which scales to large networks) or dense (MINPACK's LM, exact steps, faster
        for small networks); "auto" takes dense up to :data:`DENSE_UP_TO` unknowns.
    initial : NetworkState, optional
        Start from this state instead of :func:`initial_estimate`.
    scale_by_variance_factor : bool
        Scale ``covariance`` by σ̂0².
    allow_weak : bool
        Solve a set-up that is determined only in theory (some a-priori standard deviation
        beyond :data:`~core.network.determinacy.PRACTICAL_LIMITS`) instead of refusing it;
        its covariance will show how loose the result is.
    max_evaluations : int
        Bound on residual evaluations of LM.
    swarm, search_box : SwarmSettings, dict, optional
        PSO settings and the half-widths of its box around the initial estimate (keys of
        :data:`DEFAULT_SEARCH_BOX`).
    rng : Generator or int, optional
        Seed or Generator for the PSO.
    progress : callable, optional
        ``progress(fraction, message)`` is called as the work advances — after the checks,
        at every residual evaluation of LM (the fraction of ``max_evaluations`` used),
        after every PSO generation and at the end (1.0). It may raise to abandon the
        calibration (a user's Cancel): the exception propagates and nothing is returned.
        It does not change the result.

    Returns
    -------
    NetworkCalibration
        Stations, internals and receivers with covariances, residuals and w-tests, the
        positioning check and the solve's ``diagnostics``.

    Raises
    ------
    UnderdeterminedNetworkError
        (a :class:`TooFewObservationsError` and a :class:`GeometryError`) when the set-up
        cannot determine the unknowns — or, unless ``allow_weak``, determines them only far
        too loosely — with what to add.
    ConvergenceError
        When least squares does not converge within ``max_evaluations``.

    Examples
    --------
    001's two transmitters and six-receiver frame, scaled by the frame's distances:

    >>> import numpy as np
    >>> from core.network import network_problem
    >>> from core.scenes import seed001 as sc
    >>> stations, frame = sc.table_i_stations(), sc.table_i_frame()
    >>> angles = sc.observe(stations, frame)
    >>> angles = angles + np.random.default_rng(1).normal(scale=1e-5, size=angles.shape)
    >>> distances = [(i, j, float(np.linalg.norm(frame[i] - frame[j])))
    ...              for i, j, _ in sc.frame_distance_pairs()]
    >>> problem = network_problem([s.transmitter for s in stations], angles, sigma=1e-5,
    ...                           distances=distances, internal="none")
    >>> calibration = calibrate_network(problem)
    >>> calibration.diagnostics.converged, calibration.redundancy
    (True, 15)
    >>> calibration.summary()  # doctest: +ELLIPSIS
    'network of 2 transmitters and 6 receivers (lm); converged in ... iterations; ...'
    """
    if algorithm not in ("lm", "pso"):
        raise InputError(f"Unknown algorithm {algorithm!r}; use 'lm' or 'pso'.")
    if jacobian not in ("auto", "sparse", "dense"):
        raise InputError(f"Unknown jacobian {jacobian!r}; use 'auto', 'sparse' or 'dense'.")
    report = progress if progress is not None else _no_progress
    report(0.0, "checking the set-up")
    notes: list[str] = []
    state0, initial_method, determinacy = _checked_start(problem, initial, allow_weak, notes)
    report(_STARTED, "initial estimate made; adjusting")
    if algorithm == "lm":
        final_state, iterations, evaluations, cost, jacobian = _adjust_lm(
            problem, state0, form, jacobian, max_evaluations, report if progress else None
        )
    else:
        final_state, iterations, evaluations, cost = _adjust_pso(
            problem, state0, search_box, rng, swarm, report if progress else None, notes
        )
        form, jacobian = "paper", "none"
    report(_ADJUSTED, "covariance, residual tests and positioning check")
    calibration = _finish(
        problem,
        final_state,
        determinacy,
        scale_by_variance_factor,
        algorithm=algorithm,
        form=form,
        jacobian=jacobian,
        initial_method=initial_method,
        iterations=iterations,
        evaluations=evaluations,
        cost=cost,
        notes=notes,
    )
    report(1.0, "done")
    return calibration


def _checked_start(problem, initial, allow_weak, notes):
    """The initial state and how it was found, after checking that the set-up determines
    the unknowns (by counting, then by the Jacobian's rank at the start)."""
    counted = assess(problem)
    if not counted.determined:
        raise UnderdeterminedNetworkError(counted)
    if initial is None:
        start = initial_estimate(problem)
        state0, initial_method = start.state, start.method
        notes.extend(start.notes)
    else:
        state0, initial_method = initial, "given"
    determinacy = assess(problem, NetworkModel(problem, state0, "angle"))
    if not determinacy.determined or (not determinacy.usable and not allow_weak):
        raise UnderdeterminedNetworkError(determinacy)
    if determinacy.loose or determinacy.condition_number > 1e6:
        notes.append(determinacy.message)
    return state0, initial_method, determinacy


def _adjust_lm(problem, state0, form, jacobian, max_evaluations, report):
    """Least squares from ``state0``: (state, iterations, evaluations, cost, jacobian used)."""
    solver = NetworkModel(problem, state0, form)
    if jacobian == "auto":
        jacobian = "dense" if solver.layout.size <= DENSE_UP_TO else "sparse"
    residuals = (
        solver.residuals
        if report is None
        else _reporting(solver.residuals, report, max_evaluations)
    )
    x0 = np.zeros(solver.layout.size)
    options = dict(xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=max_evaluations, x_scale="jac")
    if jacobian == "sparse":
        # LSMR solves each trust-region step only approximately; with its default
        # tolerances the steps of a weakly conditioned network (internal parameters from a
        # small frame) stall. Solving them to rounding keeps the iteration count of exact LM.
        lsmr = dict(
            regularize=False, atol=1e-14, btol=1e-14, maxiter=max(1000, 2 * solver.layout.size)
        )
        sol = optimize.least_squares(
            residuals,
            x0,
            jac=solver.jacobian,
            method="trf",
            tr_solver="lsmr",
            tr_options=lsmr,
            **options,
        )
    else:
        sol = optimize.least_squares(
            residuals, x0, jac=solver.jacobian_dense, method="lm", **options
        )
    if sol.status <= 0 or not np.all(np.isfinite(sol.x)):
        raise ConvergenceError(
            f"The network adjustment did not converge ({sol.message}).",
            "Check the receiver numbering and the distances; if the data are right, "
            "allow more evaluations.",
        )
    iterations = int(sol.njev if sol.njev is not None else sol.nfev)
    return solver.state(sol.x)[0], iterations, int(sol.nfev), float(sol.cost), jacobian


def _adjust_pso(problem, state0, search_box, rng, swarm, report, notes):
    """001's particle swarm in a box about ``state0``: (state, generations, evaluations,
    best max |e|)."""
    paper = NetworkModel(problem, state0, "paper")
    half = _box(paper, search_box)
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    settings = swarm or SwarmSettings()

    def generation_done(generation: int, best: float) -> None:
        report(
            _STARTED + (_ADJUSTED - _STARTED) * generation / settings.max_generations,
            f"PSO generation {generation} of at most {settings.max_generations}: "
            f"max |e| {best:.3g} mm",
        )

    result = particle_swarm(
        lambda X: np.max(np.abs(paper.paper_residuals_batch(X)), axis=1),
        -half,
        half,
        generator,
        settings=settings,
        start=np.zeros(paper.layout.size),
        callback=None if report is None else generation_done,
    )
    notes.append(f"PSO stopped: {result.stopped} after {result.generations} generations.")
    if np.any(np.abs(result.x) >= 0.999 * half):
        notes.append("The PSO solution touches its search box; widen search_box.")
    return paper.state(result.x)[0], result.generations, result.evaluations, result.fitness


# Shares of the progress bar: checks and initial estimate, then the adjustment, then the rest.
_STARTED, _ADJUSTED = 0.05, 0.95


def _no_progress(fraction: float, message: str) -> None:
    pass


def _reporting(residuals, report, max_evaluations: int):
    """``residuals`` that report each evaluation as a share of the evaluation budget."""
    count = 0

    def evaluate(x):
        nonlocal count
        count += 1
        report(
            _STARTED + (_ADJUSTED - _STARTED) * min(1.0, count / max_evaluations),
            f"adjustment: evaluation {count} (at most {max_evaluations})",
        )
        return residuals(x)

    return evaluate


def _finish(problem, state, determinacy, scale_by_variance_factor, **how) -> NetworkCalibration:
    model = NetworkModel(problem, state, "angle")
    L = model.layout
    x0 = np.zeros(L.size)
    r, J = model.evaluate(x0)
    N = (J.T @ J).toarray()
    try:
        cov_apriori = np.linalg.inv(N)
    except np.linalg.LinAlgError:
        raise GeometryError(
            "The calibrated network's normal matrix is singular at the solution.",
            "Add receivers or distances; see check_determinacy().",
        ) from None
    redundancy = model.n_residuals - L.size
    chi2 = float(r @ r)
    variance_factor = chi2 / redundancy if redundancy > 0 else float("nan")
    scale = variance_factor if (scale_by_variance_factor and redundancy > 0) else 1.0
    covariance = cov_apriori * scale

    def blocks(columns):
        """Covariance blocks (K, c, c) for column sets (K, c); zero where fixed (−1)."""
        out = np.zeros((*columns.shape, columns.shape[1]))
        for index, c in enumerate(columns):
            free = c >= 0
            out[index][np.ix_(free, free)] = covariance[np.ix_(c[free], c[free])]
        return out

    stations = state.stations(problem)
    residuals, residuals_mm, normalized, w = _angle_residuals(
        problem, state, model, stations, r, J, cov_apriori
    )
    critical = critical_value(W_TEST_ALPHA)
    suspect = None
    angle_w = np.abs(w[: model.n_angles])
    if angle_w.size and angle_w.max() > critical:
        suspect = model.locate_row(int(np.argmax(angle_w)))
    distance_residuals, known_residuals = _length_residuals(problem, state.receivers)
    check = _positioning_check(problem, stations, state.receivers)
    return NetworkCalibration(
        stations=stations,
        receivers=state.receivers.copy(),
        internals=state.internals.copy(),
        parameter_names=L.names,
        covariance=covariance,
        covariance_apriori=cov_apriori,
        station_covariances=blocks(L.pose_columns),
        internal_covariances=blocks(L.internal_columns),
        receiver_covariances=blocks(L.receiver_columns),
        residuals=residuals,
        residuals_mm=residuals_mm,
        normalized_residuals=normalized,
        distance_residuals=distance_residuals,
        known_point_residuals=known_residuals,
        suspect=suspect,
        critical_value=critical,
        variance_factor=variance_factor,
        redundancy=redundancy,
        determinacy=determinacy,
        gauge=problem.gauge,
        check=check,
        transmitter_names=problem.transmitter_names,
        receiver_names=problem.receiver_names,
        **{k: v for k, v in how.items() if k != "notes"},
        notes=tuple(how["notes"]),
    )


def _angle_residuals(problem, state, model, stations, r, J, cov_apriori):
    """Per station, receiver and fan (S, M, 2): the angle residuals (rad), the same as plane
    distances (mm), and the standardized ones; and w, the standardized residual per row."""
    S, M = problem.angles.shape[:2]
    observed = problem.observed
    residuals = np.full((S, M, 2), np.nan)
    residuals_mm = np.full((S, M, 2), np.nan)
    normalized = np.full((S, M, 2), np.nan)
    q = 1.0 - np.asarray(J.multiply(J @ cov_apriori).sum(axis=1)).ravel()
    testable = q > 1e-8
    w = np.where(testable, r / np.sqrt(np.where(testable, q, 1.0)), 0.0)
    for k in range(S):
        m, j, rows = model.angle_rows(k)
        residuals[k, m, j] = r[rows] * problem.sigma[k, m, j]
        normalized[k, m, j] = w[rows]
        tx = stations[k].transmitter
        e = tx.plane_residuals(stations[k].to_tx(state.receivers), np.nan_to_num(problem.angles[k]))
        residuals_mm[k] = np.where(observed[k], e, np.nan)
    return residuals, residuals_mm, normalized, w


def _length_residuals(problem, receivers):
    """The misfit of every known distance (mm) and of every known point (K, 3) mm."""
    distance_residuals = np.array(
        [
            np.linalg.norm(receivers[d.first] - receivers[d.second]) - d.distance
            for d in problem.distances
        ]
    )
    known_residuals = np.array(
        [receivers[p.receiver] - np.array(p.coordinates) for p in problem.known_points]
    ).reshape(-1, 3)
    return distance_residuals, known_residuals


def _positioning_check(problem, stations, receivers) -> PositioningCheck:
    M = problem.angles.shape[1]
    points = np.full((M, 3), np.nan)
    std = np.full((M, 3), np.nan)
    try:
        result = intersect(stations, problem.angles, sigma=problem.sigma)
        points, std = result.points, result.std
    except TooFewObservationsError:
        pass  # no receiver is seen by two stations (a single station on known points)
    known = np.full((M, 3), np.nan)
    for p in problem.known_points:
        known[p.receiver] = points[p.receiver] - np.array(p.coordinates)
    return PositioningCheck(points, points - receivers, std, known)
