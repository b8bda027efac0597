"""Initial values for the network adjustment that need no guess from the user.

1. A rigid structure of receivers with known geometry is looked for: known points (at least
   three, not on a line) or the largest set of receivers whose distances are all known (a
   calibration frame, at least four receivers) — placed by classical multidimensional
   scaling of its distance matrix.
2. Each transmitter that sees at least four structure receivers with both fans is resected
   on the structure (:func:`core.station.resection.resect`, which copes with coplanar frames).
3. Without a structure, the two transmitters that share the most receivers are oriented
   relative to each other from the receivers' bearing lines (the linear eight-point
   essential-matrix solution with a cheirality test) and scaled by the known distances.
4. Receivers are intersected from the stations placed so far, and each remaining
   transmitter is resected on them, until every transmitter is placed.
5. The result is moved into the problem's gauge: 001's (T1 origin and axes, X towards T2)
   or the known points' datum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import FieldCalError, GeometryError
from core.geometry.rotations import fit_similarity, project_to_rotation
from core.instruments.array import ReceiverArray
from core.network.intersection import intersect
from core.network.model import NetworkProblem, NetworkState, nominal_internals
from core.network.stations import Station
from core.station.resection import resect

# Fewest structure receivers (both fans seen) to resect a transmitter on: three give up to
# four mirror-like poses, four single one out.
_MIN_RESECTION_RECEIVERS = 4
# Fewest common receivers for the eight-point relative orientation.
_MIN_RELATIVE_RECEIVERS = 8


@dataclass(frozen=True, eq=False)
class InitialEstimate:
    state: NetworkState
    method: str  # "frame", "known points" or "relative orientation"
    notes: tuple[str, ...] = ()


def _full_view(problem: NetworkProblem) -> np.ndarray:
    """(S, M) True where a transmitter saw both fans of a receiver."""
    return problem.observed.all(axis=2)


# ---------------------------------------------------------------------------- structure
def _distance_clique(problem: NetworkProblem) -> list[int]:
    """Largest set of receivers whose pairwise distances are all known (greedy, by degree)."""
    M = problem.angles.shape[1]
    known = np.zeros((M, M), dtype=bool)
    for d in problem.distances:
        known[d.first, d.second] = known[d.second, d.first] = True
    best: list[int] = []
    for start in np.argsort(-known.sum(axis=1)):
        clique = [int(start)]
        for other in np.argsort(-known.sum(axis=1)):
            if other not in clique and all(known[other, c] for c in clique):
                clique.append(int(other))
        if len(clique) > len(best):
            best = clique
    return sorted(best)


def _mds(problem: NetworkProblem, members: list[int]) -> np.ndarray:
    """Coordinates (n, 3) reproducing the members' known distances (classical MDS)."""
    index = {m: i for i, m in enumerate(members)}
    n = len(members)
    D2 = np.zeros((n, n))
    for d in problem.distances:
        if d.first in index and d.second in index:
            D2[index[d.first], index[d.second]] = D2[index[d.second], index[d.first]] = (
                d.distance**2
            )
    C = np.eye(n) - 1.0 / n
    B = -0.5 * C @ D2 @ C
    evals, evecs = np.linalg.eigh(B)
    top = np.argsort(evals)[::-1][:3]
    return evecs[:, top] * np.sqrt(np.maximum(evals[top], 0.0))


def _misfit(problem: NetworkProblem, members: list[int]) -> float:
    """Largest misfit of the members' distances after MDS, in units of its tolerance
    (20 σ_d + 1e-3 d): above 1 no set of points in space reproduces them."""
    coords = _mds(problem, members)
    index = {m: i for i, m in enumerate(members)}
    worst = 0.0
    for d in problem.distances:
        if d.first in index and d.second in index:
            fitted = np.linalg.norm(coords[index[d.first]] - coords[index[d.second]])
            worst = max(worst, abs(fitted - d.distance) / (20 * d.sigma + 1e-3 * d.distance))
    return worst


def _frame(problem: NetworkProblem, members: list[int]) -> np.ndarray:
    """The frame's coordinates, or a GeometryError naming the distance that is a blunder
    (a typo, a swapped pair): the receivers whose removal makes the rest consistent."""
    if _misfit(problem, members) <= 1.0:
        return _mds(problem, members)
    names = problem.receiver_names
    suspects = []
    if len(members) >= 5:
        suspects = [r for r in members if _misfit(problem, [m for m in members if m != r]) <= 1.0]
    blunder = [
        d for d in problem.distances if {d.first, d.second} <= set(suspects) and len(suspects) == 2
    ]
    if blunder:
        d = blunder[0]
        what = f"{names[d.first]}–{names[d.second]} ({d.distance:.3f} mm) does not fit the others"
    elif len(suspects) == 1:
        what = f"a distance to {names[suspects[0]]} does not fit the others"
    else:
        what = "more than one distance does not fit the others"
    raise GeometryError(
        f"The frame's known distances are inconsistent: {what}.",
        "Check the frame's distance table for a typo or a swapped pair of receivers.",
    )


def _structure(problem: NetworkProblem):
    """(members, coordinates, in_world, name) of the rigid structure, or None."""
    known = {p.receiver: np.array(p.coordinates) for p in problem.known_points}
    if len(known) >= 3:
        members = sorted(known)
        coords = np.array([known[m] for m in members])
        centred = coords - coords.mean(axis=0)
        s = np.linalg.svd(centred, compute_uv=False)
        if s[0] > 0 and s[1] / s[0] > 1e-3:
            return members, coords, True, "known points"
    clique = _distance_clique(problem)
    if len(clique) >= _MIN_RESECTION_RECEIVERS:
        return clique, _frame(problem, clique), False, "frame"
    return None


def _resect_on(problem, k, members, coords) -> tuple[Station, float] | None:
    """Station of transmitter k resected on structure points, and its variance factor."""
    seen = _full_view(problem)[k, members]
    if seen.sum() < _MIN_RESECTION_RECEIVERS:
        return None
    idx = np.flatnonzero(seen)
    try:
        array = ReceiverArray(coords[idx])
        result = resect(
            problem.transmitters[k],
            array,
            problem.angles[k, np.array(members)[idx]],
            sigma=problem.sigma[k, np.array(members)[idx]],
        )
    except FieldCalError:
        return None
    R, T = result.rotation, result.translation  # tx_from_structure
    return Station(problem.transmitters[k], R.T, -R.T @ T), result.variance_factor


# ---------------------------------------------------------------------------- relative orientation
def _relative_orientation(problem: NetworkProblem, a: int, b: int, common: np.ndarray):
    """Pose of transmitter b in a's frame (R, t) with |t| = 1, from common receivers."""
    ua = problem.transmitters[a].directions(problem.angles[a, common])
    ub = problem.transmitters[b].directions(problem.angles[b, common])
    # Epipolar constraint u_aᵀ [t]× R u_b = 0, linear in the nine entries of E.
    A = np.einsum("ni,nj->nij", ua, ub).reshape(len(common), 9)
    _, s, Vt = np.linalg.svd(A)
    if s[-2] < 1e-9 * s[0]:
        raise GeometryError(
            "The receivers shared by two transmitters lie (nearly) in one plane, so their "
            "relative orientation cannot be found from bearings alone.",
            "Give a calibration frame with known distances, or known points.",
        )
    U, _, Vt2 = np.linalg.svd(Vt[-1].reshape(3, 3))
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    best = None
    for Rc in (U @ W @ Vt2, U @ W.T @ Vt2):
        Rc = Rc * np.sign(np.linalg.det(Rc))
        for t in (U[:, 2], -U[:, 2]):
            # s_a u_a = s_b R u_b + t for each receiver, least squares in (s_a, s_b).
            Rub = ub @ Rc.T
            M = np.stack([ua, -Rub], axis=2)  # (n, 3, 2)
            MtM = np.einsum("nia,nib->nab", M, M)
            Mtt = np.einsum("nia,i->na", M, t)
            depths = np.linalg.solve(MtM, Mtt[..., None])[..., 0]
            positive = np.sum((depths[:, 0] > 0) & (depths[:, 1] > 0))
            if best is None or positive > best[0]:
                best = (positive, project_to_rotation(Rc), t.copy())
    if best is None or best[0] < 0.9 * len(common):
        raise GeometryError(
            "The bearings of the shared receivers do not fit one relative orientation.",
            "Check that the receivers are numbered alike for every transmitter.",
        )
    return best[1], best[2]


def _midpoints(stations: dict[int, Station], problem: NetworkProblem, receivers: np.ndarray):
    """Points (n, 3) closest to the receivers' bearing rays (no plane offsets): a
    scale-free triangulation for a network whose scale is not known yet."""
    A = np.zeros((len(receivers), 3, 3))
    b = np.zeros((len(receivers), 3))
    for k, station in stations.items():
        seen = _full_view(problem)[k, receivers]
        u = (
            station.transmitter.directions(np.nan_to_num(problem.angles[k, receivers]))
            @ station.rotation.T
        )
        proj = np.eye(3) - np.einsum("ni,nj->nij", u, u)
        A += proj * seen[:, None, None]
        b += np.einsum("nij,j->ni", proj, station.translation) * seen[:, None]
    return np.linalg.solve(A + 1e-12 * np.eye(3), b[..., None])[..., 0]


def _scale_from_distances(problem, points: np.ndarray, located: np.ndarray) -> float | None:
    ratios = []
    for d in problem.distances:
        if located[d.first] and located[d.second]:
            length = np.linalg.norm(points[d.first] - points[d.second])
            if length > 0:
                ratios.append(d.distance / length)
    return float(np.median(ratios)) if ratios else None


# ---------------------------------------------------------------------------- driver
def _place_the_rest(problem, stations: dict[int, Station]) -> dict[int, Station]:
    """Intersect receivers from the placed stations, resect the others on them; repeat."""
    S = len(problem.transmitters)
    full = _full_view(problem)
    while len(stations) < S:
        placed = sorted(stations)
        points = np.full((problem.angles.shape[1], 3), np.nan)
        if len(placed) >= 2:
            result = intersect([stations[k] for k in placed], problem.angles[placed])
            points = result.points
        located = np.flatnonzero(np.isfinite(points).all(axis=1))
        progress = False
        for k in range(S):
            if k in stations:
                continue
            members = [int(m) for m in located if full[k, m]]
            placed_k = _resect_on(problem, k, members, points[members]) if members else None
            if placed_k is not None:
                stations[k] = placed_k[0]
                progress = True
        if not progress:
            missing = [problem.transmitter_names[k] for k in range(S) if k not in stations]
            raise GeometryError(
                f"{', '.join(missing)} shares too few receivers with the transmitters already "
                f"placed (it needs at least {_MIN_RESECTION_RECEIVERS} seen with both fans).",
                "Place receivers where every transmitter and at least one other can see them.",
            )
    return stations


def _to_001_gauge(stations: dict[int, Station]) -> tuple[np.ndarray, np.ndarray]:
    """world_from_current (R, t) that puts T1 at the origin with its axes, X towards T2."""
    t1 = stations[0].translation
    z = stations[0].rotation[:, 2]
    to_t2 = stations[1].translation - t1
    x = to_t2 - (to_t2 @ z) * z
    if np.linalg.norm(x) < 1e-6 * max(np.linalg.norm(to_t2), 1.0):
        raise GeometryError(
            "T2 stands on T1's axis, so 001's X axis (towards T2's projection) is undefined.",
            "Set the second transmitter up beside the first, not above it.",
        )
    x /= np.linalg.norm(x)
    R = np.array([x, np.cross(z, x), z])
    return R, -R @ t1


def initial_estimate(problem: NetworkProblem) -> InitialEstimate:
    """Poses, internals (nominal) and receiver positions to start the adjustment from.

    The stations are placed on a calibration frame or known points when the problem has
    them (:func:`_stations_on_structure`), else by the relative orientation of the two
    transmitters that share the most receivers (:func:`_stations_by_bearings`); the rest
    are resected on what those two locate, the gauge is fixed, and every receiver is
    intersected.
    """
    S = problem.angles.shape[0]
    notes: list[str] = []
    structure = _structure(problem)
    stations, method, in_world = {}, "relative orientation", False
    if structure is not None:
        stations, method, in_world = _stations_on_structure(problem, structure, notes)
    if not stations:
        stations = _stations_by_bearings(problem)
    stations = _place_the_rest(problem, stations)
    R_w, t_w = _gauge(problem, stations, in_world)
    placed = [
        Station(
            stations[k].transmitter, R_w @ stations[k].rotation, R_w @ stations[k].translation + t_w
        )
        for k in range(S)
    ]
    receivers = _receivers(problem, placed, structure if not in_world else None)
    state = NetworkState(
        np.stack([s.rotation for s in placed]),
        np.stack([s.translation for s in placed]),
        nominal_internals(problem),
        receivers,
    )
    return InitialEstimate(state, method, tuple(notes))


def _stations_on_structure(problem, structure, notes):
    """Each transmitter resected on the frame or known points: (stations, method, whether
    they are in the world frame already). MDS cannot tell a frame from its mirror image, so
    a frame without world coordinates is tried both ways and the better fit kept."""
    S = problem.angles.shape[0]
    members, coords, in_world, method = structure
    candidates = [coords] if in_world else [coords, coords * [1.0, 1.0, -1.0]]
    best = None
    for version in candidates:
        trial = {}
        quality = []
        for k in range(S):
            placed = _resect_on(problem, k, members, version)
            if placed is not None:
                trial[k] = placed[0]
                quality.append(placed[1])
        if trial and (best is None or (len(trial), -np.nanmax(quality)) > best[0]):
            best = ((len(trial), -np.nanmax(quality)), trial)
    if best is None:
        notes.append("No transmitter sees enough of the frame; starting from bearings.")
        return {}, "relative orientation", False
    return best[1], method, in_world


def _stations_by_bearings(problem) -> dict[int, Station]:
    """Two transmitters placed by their relative orientation on the receivers they share,
    scaled by a known distance or known points among those receivers."""
    M = problem.angles.shape[1]
    full = _full_view(problem)
    pair_counts = full.astype(int) @ full.T.astype(int)
    np.fill_diagonal(pair_counts, -1)
    a, b = np.unravel_index(np.argmax(pair_counts), pair_counts.shape)
    common = np.flatnonzero(full[a] & full[b])
    if len(common) < _MIN_RELATIVE_RECEIVERS:
        raise GeometryError(
            "There is no calibration frame (four or more receivers with all distances "
            "known, or three known points) and no two transmitters share "
            f"{_MIN_RELATIVE_RECEIVERS} receivers, so the network cannot be started.",
            "Add a calibration frame or known points, or more receivers seen by two transmitters.",
        )
    R, t = _relative_orientation(problem, int(a), int(b), common)
    pair = {int(a): Station(problem.transmitters[a], np.eye(3), np.zeros(3))}
    pair[int(b)] = Station(problem.transmitters[b], R, t)
    located = np.zeros(M, dtype=bool)
    located[common] = True
    points = np.zeros((M, 3))
    points[common] = _midpoints(pair, problem, common)
    scale = _scale_from_distances(problem, points, located)
    if scale is None and len(problem.known_points) >= 2:
        known = [p for p in problem.known_points if located[p.receiver]]
        if len(known) >= 3:
            _, _, scale = fit_similarity(
                points[[p.receiver for p in known]], np.array([p.coordinates for p in known])
            )
    if scale is None:
        raise GeometryError(
            "The scale of the network is unknown: no known distance or known point joins "
            "receivers that two transmitters share.",
            "Add a scale bar (a known distance) between receivers both transmitters see.",
        )
    return {k: Station(s.transmitter, s.rotation, s.translation * scale) for k, s in pair.items()}


def _gauge(problem, stations, in_world):
    """The rotation and translation that put the stations in the problem's gauge: 001's
    (T1 at the origin, X toward T2), the frame's own, or the known points' frame."""
    if problem.gauge == "001":
        return _to_001_gauge(stations)
    if in_world:
        return np.eye(3), np.zeros(3)
    S = problem.angles.shape[0]
    result = intersect([stations[k] for k in range(S)], problem.angles)
    known = [p for p in problem.known_points if result.determined[p.receiver]]
    if len(known) < 3:
        raise GeometryError(
            "Fewer than three known points can be intersected, so the network cannot be "
            "tied to their frame.",
            "Give at least three known points that two transmitters see.",
        )
    R_w, t_w, _ = fit_similarity(
        result.points[[p.receiver for p in known]],
        np.array([p.coordinates for p in known]),
        with_scale=False,
    )
    return R_w, t_w


def _receivers(problem, placed, structure) -> np.ndarray:
    """Every receiver intersected from the placed stations; frame receivers nobody can
    intersect keep their frame coordinates carried along, fixed known points theirs."""
    receivers = intersect(placed, problem.angles).points
    if structure is not None:
        members, coords = structure[0], structure[1]
        lost = [i for i, m in enumerate(members) if not np.isfinite(receivers[m]).all()]
        if lost:
            fit = [i for i, m in enumerate(members) if np.isfinite(receivers[m]).all()]
            if len(fit) >= 3:
                Rf, tf, _ = fit_similarity(
                    coords[fit], receivers[np.array(members)[fit]], with_scale=False
                )
                for i in lost:
                    receivers[members[i]] = Rf @ coords[i] + tf
    for p in problem.known_points:
        if p.sigma == 0 or not np.isfinite(receivers[p.receiver]).all():
            receivers[p.receiver] = p.coordinates
    if not np.isfinite(receivers).all():
        lost = [
            problem.receiver_names[m] for m in np.flatnonzero(~np.isfinite(receivers).all(axis=1))
        ]
        raise GeometryError(
            f"Receiver(s) {', '.join(lost)} cannot be located: each needs two transmitters' "
            "fans (or known coordinates).",
            "Make sure every receiver is seen by at least two transmitters.",
        )
    return receivers
