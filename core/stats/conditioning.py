"""When a normal matrix is too ill-conditioned to trust its inverse.

Beyond a condition number of 10¹² a double-precision solve keeps fewer than four significant
digits (machine ε ≈ 2·10⁻¹⁶), so a covariance from it would state a precision it does not
have. Every solver refuses, or reports the geometry as degenerate, past this one limit.
"""

from __future__ import annotations

#: Largest condition number of a normal matrix whose solve and inverse are trusted.
MAX_CONDITION = 1e12
