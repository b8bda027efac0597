"""The diagnostics every solver result carries, in one shape: did it converge, in how many
iterations, the a-posteriori variance factor σ̂0², the global (χ²) test and the notes.

A result keeps its own fields (they are stored in project files under their names); its
``diagnostics`` property gathers them into a :class:`SolveDiagnostics`, so that a log line,
a page headline and a report read every solver the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy import stats


def chi2_tail(chi2: float, dof: int) -> float:
    """Probability of a χ² this large or larger with ``dof`` degrees of freedom, if the
    a-priori sigmas are right (NaN without redundancy).

    >>> round(chi2_tail(3.0, 3), 3)
    0.392
    >>> math.isnan(chi2_tail(0.0, 0))
    True
    """
    if dof <= 0 or not math.isfinite(chi2):
        return math.nan
    return float(stats.chi2.sf(chi2, dof))


@dataclass(frozen=True)
class SolveDiagnostics:
    """How a solve went, in the same words for every solver.

    Attributes:
        converged: the iteration met its tolerance (a closed-form solve always has).
        iterations: iterations taken (0 for a closed form).
        variance_factor: σ̂0², the weighted squared residuals over the redundancy (≈ 1 when
            the a-priori sigmas are right; NaN without redundancy).
        redundancy: observations minus unknowns.
        global_test_p: the χ² tail probability of the residuals (NaN without redundancy).
        alpha: the significance level the global test is judged at.
        notes: remarks for the user.
    """

    converged: bool
    iterations: int
    variance_factor: float
    redundancy: int
    global_test_p: float
    alpha: float
    notes: tuple[str, ...] = ()

    @property
    def global_test_passed(self) -> bool | None:
        """True or False when there is redundancy to test, None when there is none."""
        if not math.isfinite(self.global_test_p):
            return None
        return self.global_test_p >= self.alpha

    def summary(self) -> str:
        """One line for logs.

        >>> SolveDiagnostics(True, 4, 1.08, 12, 0.37, 0.05).summary()  # doctest: +ELLIPSIS
        'converged in 4 iterations; σ̂0² 1.08 (redundancy 12); global test passed (p 0.37 ...'
        """
        how = "converged" if self.converged else "did NOT converge"
        parts = [f"{how} in {self.iterations} iteration{'s' if self.iterations != 1 else ''}"]
        parts.append(f"σ̂0² {self.variance_factor:.3g} (redundancy {self.redundancy})")
        passed = self.global_test_passed
        if passed is None:
            parts.append("no global test (no redundancy)")
        elif passed:
            parts.append(f"global test passed (p {self.global_test_p:.2g} ≥ α {self.alpha:g})")
        else:
            parts.append(f"global test FAILED (p {self.global_test_p:.2g} < α {self.alpha:g})")
        if self.notes:
            parts.append(f"{len(self.notes)} note{'s' if len(self.notes) != 1 else ''}")
        return "; ".join(parts)


def alpha_of(critical_value: float) -> float:
    """The two-sided significance level of a standard-normal critical value (for results
    that store the w-test's threshold rather than its level).

    >>> round(alpha_of(3.2905), 4)
    0.001
    """
    return float(2.0 * stats.norm.sf(critical_value))
