"""The P3P start as it was before it was vectorized (issue 22), kept as the tests' reference:
a 2001-point grid per interval and branch of the angle ξ, then Brent's method on every sign
change, one triple after the other; and the largest triangles chosen by Python loops."""

import numpy as np
from scipy import optimize


def p3p_depths_scalar(bearings: np.ndarray, x: np.ndarray) -> list[np.ndarray]:
    """Distances (s1, s2, s3) along three unit bearings that reproduce the three pairwise
    distances of the array points x (3, 3): all real solutions of the P3P problem.

    The triangle (origin, P1, P2) is parametrized by its angle ξ at P2 (law of sines), which
    covers both branches of s2 smoothly; s3 follows from |P1 − P3| on two branches, and the
    roots of the remaining condition |P2 − P3| = a are bracketed on a dense grid and polished
    with Brent's method. No closed-form quartic is needed, and none of its degeneracies.
    """
    b1, b2, b3 = bearings
    a = np.linalg.norm(x[1] - x[2])
    b = np.linalg.norm(x[0] - x[2])
    c = np.linalg.norm(x[0] - x[1])
    cos_a, cos_b, cos_g = b2 @ b3, b1 @ b3, b1 @ b2
    sin_b = np.sqrt(max(1.0 - cos_b**2, 0.0))
    sin_g = np.sqrt(max(1.0 - cos_g**2, 0.0))
    gamma = np.arccos(np.clip(cos_g, -1.0, 1.0))
    if sin_g < 1e-12:
        return []

    def depths(xi, branch):
        s1 = c * np.sin(xi) / sin_g
        s2 = c * np.sin(xi + gamma) / sin_g
        disc = b**2 - (s1 * sin_b) ** 2
        s3 = s1 * cos_b + branch * np.sqrt(np.maximum(disc, 0.0))
        return s1, s2, s3, disc

    def condition(xi, branch):
        _, s2, s3, _ = depths(xi, branch)
        return s2**2 + s3**2 - 2 * s2 * s3 * cos_a - a**2

    # s3 is real only where s1 sin β ≤ b, i.e. sin ξ ≤ k. Sample each valid interval with its
    # exact end points (where the two s3 branches meet and a root may sit) and points that
    # cluster towards the ends, where F has square-root behaviour.
    upper = np.pi - gamma
    k = b * sin_g / (c * sin_b) if sin_b > 0 else np.inf
    if k >= 1.0:
        intervals = [(0.0, upper)]
    else:
        edge = np.arcsin(k)
        intervals = [(0.0, min(edge, upper)), (np.pi - edge, upper)]
    u = (1.0 - np.cos(np.linspace(0.0, np.pi, 2001))) / 2.0
    solutions = []
    for lo, hi in intervals:
        if hi <= lo:
            continue
        grid = lo + (hi - lo) * u
        grid[0], grid[-1] = lo + 1e-12 * (hi - lo), hi - 1e-12 * (hi - lo)
        for branch in (1.0, -1.0):
            F = condition(grid, branch)
            # A product ≤ 0 between two different values brackets a root; NaN (a degenerate
            # triangle) brackets nothing.
            sign_change = np.flatnonzero((F[:-1] * F[1:] <= 0.0) & (F[:-1] != F[1:]))
            for i in sign_change:
                try:
                    xi = optimize.brentq(
                        condition, grid[i], grid[i + 1], args=(branch,), xtol=1e-15
                    )
                except ValueError:  # the scalar F rounds to the sign of its neighbour
                    continue
                d1, d2, d3, _ = depths(xi, branch)
                if d1 > 0 and d2 > 0 and d3 > 0:
                    solutions.append(np.array([d1, d2, d3]))
    return solutions


def well_spread_triples_scalar(x: np.ndarray, count: int) -> list[tuple[int, int, int]]:
    """Up to ``count`` triples of the points x (m, 3) for P3P: the largest triangles, each
    new one sharing at most one point with those already taken while such triples remain
    (so that one bad receiver cannot spoil every start), then the next largest."""
    m = len(x)
    triples = [(i, j, k) for i in range(m) for j in range(i + 1, m) for k in range(j + 1, m)]
    areas = [np.linalg.norm(np.cross(x[j] - x[i], x[k] - x[i])) for i, j, k in triples]
    by_area = [triples[i] for i in np.argsort(areas)[::-1]]
    chosen: list[tuple[int, int, int]] = []
    for triple in by_area:
        if len(chosen) == count:
            return chosen
        if all(len(set(triple) & set(c)) <= 1 for c in chosen):
            chosen.append(triple)
    for triple in by_area:
        if len(chosen) == count:
            break
        if triple not in chosen:
            chosen.append(triple)
    return chosen
