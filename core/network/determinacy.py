"""Is a network calibration determined? Counting (001 eq 25) and the Jacobian's rank.

**Counting.** 001 eq 25 reads 2mn + m(m − 1)/2 ≥ 10n + 3m: every receiver seen by every
transmitter gives two angles, all distances are known, and every transmitter has 6 pose
and 4 internal unknowns. It counts the 6 parameters that only fix the gauge (T1's origin
and axes, the direction to T2) as unknowns, so it asks for six equations more than the
problem needs — and it would count a network without any distance as determined once it
has enough receivers, although nothing then fixes its scale. FieldCal counts what is
actually given:

    equations = observed angles + known distances + 3 × known points with a sigma
    unknowns  = Σ free pose parameters + Σ estimated internals + 3 × receivers not fixed

where the free pose parameters already leave out the gauge (see :mod:`core.network.model`).
On top of the total it checks each part: scale needs a distance or two known points, each
receiver two transmitters and three angles, each transmitter as many angles as it has
unknowns. Both counts are reported; the decision uses FieldCal's.

**Rank.** Counting cannot see geometry: a coplanar frame, receivers on one line through a
transmitter, internal parameters that trade against the pose. So the Jacobian at the
initial estimate is examined: its columns are equilibrated and the eigenvalues of JᵀJ
give the singular values; one below 1e-7 of the largest (1e-14 in JᵀJ, well above
rounding) is a direction the data do not fix. The parameters that move in it are named.

**Precision.** Full rank is not enough: 001's own scene (a 0.4 m × 0.6 m planar frame 11 m
from both transmitters) has full rank with all internal parameters free, but angles of 2″
then leave φ and θoff uncertain by degrees and the receivers' heights by metres. So the
a-priori standard deviations ((JᵀWJ)⁻¹ with the given sigmas) are compared with
:data:`PRACTICAL_LIMITS`; beyond them the set-up is reported as determined only in theory,
naming the loosest parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import sparse

from core.errors import FieldCalError
from core.network.initial import initial_estimate
from core.network.model import NetworkModel, NetworkProblem, NetworkState, nominal_internals

# Singular-value ratio of the equilibrated Jacobian below which a direction is unfixed.
RANK_TOLERANCE = 1e-7
# Above this condition number the problem is determined but weak: it is said so.
WEAK_CONDITION = 1e6

#: A-priori standard deviations beyond which a determined parameter is of no practical use:
#: a pose or internal angle uncertain by more than 0.01 rad (34′), a length by more than
#: 100 mm. A set-up that leaves any parameter that loose is "determined only in theory".
PRACTICAL_LIMITS = {"rad": 0.01, "mm": 100.0}


@dataclass(frozen=True)
class Determinacy:
    """The verdict on a set-up, and what to add when it is not determined.

    Attributes:
        equations, unknowns, redundancy: FieldCal's gauge-aware count.
        paper_equations, paper_unknowns: 001 eq 25 as printed (all 10 parameters per
            transmitter, no gauge), for comparison.
        gauge: "001" or "datum"; gauge_constraints: parameters the gauge fixes.
        rank, columns: numerical rank of the Jacobian and its column count (None when
            counting already failed or the initial estimate could not be made).
        condition_number: of the equilibrated Jacobian.
        unfixed: names of the parameters in the directions the data do not fix.
        loose: (name, a-priori standard deviation, unit) of parameters beyond
            :data:`PRACTICAL_LIMITS`, loosest first.
        problems: one sentence per defect found.
        advice: what to add.
        determined: the verdict on mathematical determinacy (count and rank).
    """

    equations: int
    unknowns: int
    redundancy: int
    paper_equations: int
    paper_unknowns: int
    gauge: str
    gauge_constraints: int
    rank: int | None
    columns: int
    condition_number: float
    unfixed: tuple[str, ...]
    loose: tuple[tuple[str, float, str], ...]
    problems: tuple[str, ...]
    advice: tuple[str, ...]
    determined: bool

    @property
    def usable(self) -> bool:
        """Determined, and no parameter looser than :data:`PRACTICAL_LIMITS`."""
        return self.determined and not self.loose

    @property
    def message(self) -> str:
        if not self.determined:
            return "The network is not determined: " + " ".join(self.problems)
        counted = (
            f"{self.equations} equations for {self.unknowns} unknowns (redundancy "
            f"{self.redundancy})" + (f", Jacobian of full rank {self.rank}" if self.rank else "")
        )
        if self.loose:
            listed = ", ".join(f"{n} ± {_format(v, u)}" for n, v, u in self.loose[:4])
            return (
                f"The network is determined only in theory ({counted}): for the given angle "
                f"sigmas {listed} {'are' if len(self.loose) > 1 else 'is'} beyond any "
                "practical use."
            )
        text = f"The network is determined: {counted}."
        if self.condition_number > WEAK_CONDITION:
            text += f" It is weak (condition number {self.condition_number:.1e})."
        return text

    @property
    def hint(self) -> str:
        return " ".join(self.advice)


def _counts(problem: NetworkProblem, model: NetworkModel):
    S = problem.angles.shape[0]
    observed = problem.observed
    weighted_known = sum(1 for p in problem.known_points if p.sigma > 0)
    equations = int(observed.sum()) + len(problem.distances) + 3 * weighted_known
    unknowns = model.layout.size
    fixed = problem.fixed_receivers
    internal = sum(len(names) for names in problem.internal)
    # 001 eq 25, literally: ten parameters per transmitter, receivers unknown unless fixed
    # (its case (1)), known points not counted as equations.
    paper_equations = int(observed.sum()) + len(problem.distances)
    paper_unknowns = 10 * S + 3 * int((~fixed).sum())
    gauge_constraints = 6 * S + internal + 3 * int((~fixed).sum()) - unknowns
    return equations, unknowns, paper_equations, paper_unknowns, gauge_constraints


def _local_problems(problem: NetworkProblem, model: NetworkModel):
    """Defects of single parts (scale, a receiver, a transmitter) and what to add."""
    S, M = problem.angles.shape[:2]
    observed = problem.observed
    problems, advice = [], []
    if problem.gauge == "001" and not problem.distances:
        problems.append("No known distance fixes the scale of the network.")
        advice.append("Add at least one known distance between two receivers (a scale bar).")
    touching = np.zeros(M, dtype=int)
    for d in problem.distances:
        touching[d.first] += 1
        touching[d.second] += 1
    for p in problem.known_points:
        if p.sigma > 0:
            touching[p.receiver] += 3
    fixed = problem.fixed_receivers
    for m in range(M):
        if fixed[m]:
            continue
        seen_by = np.flatnonzero(observed[:, m].any(axis=1))
        angles = int(observed[:, m].sum())
        if len(seen_by) < 2 or angles < 3:
            who = ", ".join(problem.transmitter_names[k] for k in seen_by) or "no transmitter"
            problems.append(
                f"Receiver {problem.receiver_names[m]} is seen by {who} only ({angles} angle(s)); "
                "its position needs fans of two transmitters."
            )
            advice.append(
                f"Let a second transmitter see {problem.receiver_names[m]}, give its known "
                "coordinates, or leave it out."
            )
    L = model.layout
    for k in range(S):
        own = int((L.pose_columns[k] >= 0).sum() + (L.internal_columns[k] >= 0).sum())
        both = int(observed[k].all(axis=1).sum())
        if observed[k].sum() < own or both < 3:
            problems.append(
                f"Transmitter {problem.transmitter_names[k]} has {int(observed[k].sum())} angles "
                f"({both} receivers with both fans) for {own} unknowns of its own."
            )
            advice.append(
                f"Let {problem.transmitter_names[k]} see more receivers"
                + (" or fix its internal parameters" if problem.internal[k] else "")
                + "."
            )
    return problems, advice


def _count(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"


def _deficit_advice(problem: NetworkProblem, deficit: int) -> str:
    S = len(problem.transmitters)
    options = [_count(deficit, "more known distance") + " between receivers"]
    options.append(_count(math.ceil(deficit / 3), "known point"))
    if 2 * S > 3:
        who = "both transmitters" if S == 2 else f"all {S} transmitters"
        options.append(
            _count(math.ceil(deficit / (2 * S - 3)), "more receiver") + f" seen by {who}"
        )
    internal = sum(len(names) for names in problem.internal)
    if internal:
        options.append(f"estimate fewer internal parameters ({internal} now)")
    return "Add " + ", or ".join(options) + "."


def _format(value: float, unit: str) -> str:
    if unit == "rad":
        return f"{np.degrees(value):.3g}°"
    return f"{value:.3g} mm" if value < 1000 else f"{value / 1000:.3g} m"


def _unit(name: str) -> str:
    what = name.split(".")[-1]
    return "rad" if what in ("rx", "ry", "rz", "phi1", "phi2", "theta_off") else "mm"


@dataclass(frozen=True, eq=False)
class _Spectrum:
    """Eigen-decomposition of the column-equilibrated normal matrix (one for rank and
    precision: it is the costly part for large networks)."""

    norms: np.ndarray  # column norms of the weighted Jacobian
    singular: np.ndarray  # singular values of the equilibrated Jacobian, ascending
    vectors: np.ndarray  # right singular vectors as columns

    @classmethod
    def of(cls, model: NetworkModel) -> _Spectrum:
        J = model.jacobian(np.zeros(model.layout.size))
        norms = np.sqrt(np.asarray(J.multiply(J).sum(axis=0)).ravel())
        scaled = J @ sparse.diags(1.0 / np.where(norms == 0, 1.0, norms))
        evals, evecs = np.linalg.eigh((scaled.T @ scaled).toarray())
        return cls(norms, np.sqrt(np.clip(evals, 0.0, None)), evecs)


def _loose(model: NetworkModel, spectrum: _Spectrum) -> tuple[tuple[str, float, str], ...]:
    """Parameters whose a-priori standard deviation exceeds the practical limits."""
    inverse = 1.0 / spectrum.singular**2
    variance = (spectrum.vectors**2 @ inverse) / spectrum.norms**2
    std = np.sqrt(variance)
    rows = []
    for name, value in zip(model.layout.names, std, strict=True):
        unit = _unit(name)
        if value > PRACTICAL_LIMITS[unit]:
            rows.append((value / PRACTICAL_LIMITS[unit], name, float(value), unit))
    rows.sort(reverse=True)
    return tuple((name, value, unit) for _, name, value, unit in rows)


def _rank(model: NetworkModel, spectrum: _Spectrum):
    """(rank, condition number, names of the parameters in the unfixed directions)."""
    singular = spectrum.singular
    top = singular[-1] if singular.size else 0.0
    small = (singular <= RANK_TOLERANCE * top) | (top == 0)
    names: list[str] = []
    for i in np.flatnonzero(small):
        v = np.abs(spectrum.vectors[:, i])
        for c in np.flatnonzero(v > 0.3 * v.max()):
            if model.layout.names[c] not in names:
                names.append(model.layout.names[c])
    positive = singular[~small]
    condition = float(top / positive[0]) if positive.size else float("inf")
    return int(np.sum(~small)), condition, tuple(names)


def _rank_advice(problem: NetworkProblem, names: tuple[str, ...]) -> str:
    internal = [n for n in names if n.split(".")[-1] in ("phi1", "phi2", "theta_off", "delta_z")]
    owners = [n.split(".")[0] for n in names]
    receivers = [r for r in problem.receiver_names if r in owners]
    parts = []
    if internal:
        parts.append(
            "fix the internal parameters " + ", ".join(internal[:6]) + " (internal='none' or a "
            "shorter list)"
        )
    if receivers:
        parts.append(
            "add receivers away from the plane or line of "
            + ", ".join(receivers[:6])
            + (" …" if len(receivers) > 6 else "")
        )
    parts.append("add known points or distances in other directions")
    return "To fix them: " + "; or ".join(parts) + "."


def check_determinacy(problem: NetworkProblem, initial: NetworkState | None = None) -> Determinacy:
    """Is the set-up determined? Counting first; if that passes, the rank and a-priori
    precision of the Jacobian at ``initial`` (by default :func:`initial_estimate`'s)."""
    counted = assess(problem)
    if not counted.determined:
        return counted
    if initial is None:
        try:
            initial = initial_estimate(problem).state
        except FieldCalError as error:  # the set-up cannot even be started
            return replace(
                counted,
                problems=(error.message,),
                advice=(error.hint or "",),
                determined=False,
            )
    return assess(problem, NetworkModel(problem, initial))


def assess(problem: NetworkProblem, model: NetworkModel | None = None) -> Determinacy:
    """Count equations and unknowns; with ``model`` (at an initial estimate) also check the
    rank and precision of its Jacobian."""
    count_model = model or NetworkModel(problem, _placeholder_state(problem))
    equations, unknowns, paper_eq, paper_unk, gauge = _counts(problem, count_model)
    problems, advice = _local_problems(problem, count_model)
    if equations < unknowns:
        problems.insert(
            0, f"{equations} equations for {unknowns} unknowns ({unknowns - equations} missing)."
        )
        advice.append(_deficit_advice(problem, unknowns - equations))
    rank, condition, unfixed, loose = None, float("nan"), (), ()
    if not problems and model is not None:
        spectrum = _Spectrum.of(model)
        rank, condition, unfixed = _rank(model, spectrum)
        if rank < unknowns:
            problems.append(
                f"The Jacobian has rank {rank} for {unknowns} unknowns: the data do not fix "
                f"{', '.join(unfixed)}."
            )
            advice.append(_rank_advice(problem, unfixed))
        else:
            loose = _loose(model, spectrum)
            if loose:
                advice.append(_rank_advice(problem, tuple(n for n, _, _ in loose)))
    return Determinacy(
        equations=equations,
        unknowns=unknowns,
        redundancy=equations - unknowns,
        paper_equations=paper_eq,
        paper_unknowns=paper_unk,
        gauge=problem.gauge,
        gauge_constraints=gauge,
        rank=rank,
        columns=unknowns,
        condition_number=condition,
        unfixed=unfixed,
        loose=loose,
        problems=tuple(problems),
        advice=tuple(advice),
        determined=not problems,
    )


def _placeholder_state(problem: NetworkProblem) -> NetworkState:
    """A state of the right shapes for counting only (values are never evaluated)."""
    S, M = problem.angles.shape[:2]
    return NetworkState(
        np.broadcast_to(np.eye(3), (S, 3, 3)).copy(),
        np.zeros((S, 3)),
        nominal_internals(problem),
        np.zeros((M, 3)),
    )
