"""Robust weights for iteratively reweighted least squares: IGG (001 eqs 37–42) and Huber.

Both act on *standardized* residuals u = v / (σ0 σ √q): v the residual, σ its a-priori
standard deviation, q its redundancy number (the diagonal of Q_vv = I − A N⁻¹ Aᵀ W) and σ0
the scale (1 when the a-priori σ is trusted, else estimated). Standardizing by √q matters:
an observation with little redundancy shows only a fraction q of its own error in its
residual, so comparing raw residuals would blame the wrong observation.

* IGG (Zhou Jiangwen 1989, 001 ref. 25; the ρ of 001 eq 42 with c = k0 σ0 σ, b = k1 σ0 σ):
  weight 1 for |u| < k0, k0/|u| for k0 ≤ |u| < k1, 0 from k1 on
  (:func:`igg_weights`). FieldCal uses k0 = 1.5 and
  k1 = 3.0, the usual choice of that literature (k0 ∈ [1.0, 1.5], k1 ∈ [2.5, 3.0]). Zero
  weights are given one observation per estimate and round (:meth:`RobustWeights.reweight`).
* Huber: weight 1 for |u| ≤ c, c/|u| beyond; c = 1.345 gives 95 % efficiency for normal
  errors.

Every weight is exactly 1 while all |u| stay below k0 (c), so the estimate is then the plain
least-squares one — the property 001 states below eq 42.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError


def igg_weights(standardized, c: float = 1.5, b: float = 3.0) -> np.ndarray:
    """IGG weight function (001 eq 42) of standardized residuals; NaN residuals weigh 1."""
    if not 0.0 < c < b:
        raise InputError(
            f"IGG thresholds must satisfy 0 < c < b; got c = {c}, b = {b}.",
            "The usual choice is c = 1.5 and b = 3.0 (in standard deviations).",
        )
    u = np.abs(np.asarray(standardized, dtype=float))
    q = np.ones_like(u)
    middle = (u >= c) & (u < b)
    q[middle] = c / u[middle]
    q[u >= b] = 0.0
    return q


# 1 / Φ⁻¹(3/4): turns a median absolute deviation into a standard deviation for normal data.
MAD_TO_SIGMA = 1.482602218505602

#: Correlation of two standardized residuals beyond which a gross error in one cannot be told
#: from one in the other (their w-tests see the same thing).
MAX_CORRELATION = 0.99

#: Fewest standardized residuals from which a scale is estimated instead of assumed.
MIN_SCALE_SAMPLE = 20


@dataclass(frozen=True)
class RobustWeights:
    """A weight function q(u) of standardized residuals (see the module docstring)."""

    name: str
    k0: float
    k1: float | None = None

    def __post_init__(self) -> None:
        if not self.k0 > 0 or (self.k1 is not None and not self.k1 > self.k0):
            raise InputError("Robust constants must satisfy 0 < k0 < k1.")

    def weights(self, u: np.ndarray) -> np.ndarray:
        if self.k1 is not None:
            return igg_weights(u, self.k0, self.k1)
        a = np.abs(np.asarray(u, dtype=float))
        with np.errstate(divide="ignore"):
            return np.where(a <= self.k0, 1.0, self.k0 / a)

    def reweight(self, u: np.ndarray, current: np.ndarray, correlation=None, hysteresis=False):
        """New weights (K, M) for K observations of each of M estimates (points).

        ``u`` (K, M): standardized residuals (NaN: untestable, weight 1); ``current``: the
        weights they were computed with; ``correlation(a, b)``: optional, the correlation
        (M,) of the standardized residuals of observations ``a`` (M,) and ``b`` (M,).

        Beyond k1 only one observation per estimate is rejected per round — the one with
        the largest |u| among those not yet rejected — while the others beyond k1 are
        down-weighted as between k0 and k1: a gross error smears into the residuals of the
        observations it shares the estimate with, and rejecting all of them at once would
        throw good observations away (data snooping has the same rule). A rejected
        observation still beyond k1 stays rejected without taking the round's rejection;
        one whose |u| has fallen below k1 comes back with its weight. With ``hysteresis``
        it comes back only below k0: the gap between k0 and k1 keeps an observation near k1
        from flipping in and out for ever (IGG's weight jumps from k0/k1 to 0 there). A
        docking uses that: its consensus start may reject a good point on a few points'
        evidence, which the full solution then clears. If the worst observation's
        residual is correlated with the runner-up's beyond :data:`MAX_CORRELATION`, the two
        cannot be told apart and nothing is rejected for that estimate.

        Returns ``(weights, inseparable)``, the latter (M,) True where a rejection was due
        but the culprit cannot be identified.
        """
        a = np.abs(np.asarray(u, dtype=float))
        a = np.where(np.isfinite(a), a, 0.0)
        w = self.weights(a)
        columns = np.arange(a.shape[1])
        inseparable = np.zeros(a.shape[1], dtype=bool)
        if self.k1 is None:
            return w, inseparable
        beyond = a >= self.k1
        stays_rejected = current == 0.0
        candidates = np.where(beyond & ~stays_rejected, a, 0.0)
        worst = np.argmax(candidates, axis=0)
        due = candidates[worst, columns] > 0
        if correlation is not None and due.any():
            others = np.where(current == 0.0, -1.0, a)
            others[worst, columns] = -1.0
            runner_up = np.argmax(others, axis=0)
            rho = np.abs(correlation(worst, runner_up))
            inseparable = due & (rho > MAX_CORRELATION)
            due &= ~inseparable
        reject = np.zeros_like(beyond)
        reject[worst, columns] = due
        reject |= stays_rejected
        with np.errstate(divide="ignore"):
            softened = self.k0 / a
        weights = np.where(beyond & ~reject, softened, w)
        if hysteresis:
            weights[stays_rejected & (a >= self.k0)] = 0.0
        return weights, inseparable


IGG = RobustWeights("igg", 1.5, 3.0)
HUBER = RobustWeights("huber", 1.345)


def robust_weights(spec) -> RobustWeights | None:
    """``None``, ``"igg"``, ``"huber"`` or a :class:`RobustWeights` with own constants."""
    if spec is None or isinstance(spec, RobustWeights):
        return spec
    if isinstance(spec, str) and spec.lower() in ("igg", "huber"):
        return IGG if spec.lower() == "igg" else HUBER
    raise InputError(
        f"Unknown robust estimator {spec!r}.",
        "Use robust=None (plain least squares), 'igg' or 'huber'.",
    )


def mad_scale(u: np.ndarray) -> float:
    """Robust scale σ̂0 = 1.4826 · median |u| of standardized residuals (NaN ignored)."""
    a = np.abs(np.asarray(u, dtype=float))
    a = a[np.isfinite(a)]
    if a.size == 0:
        return float("nan")
    return float(MAD_TO_SIGMA * np.median(a))
