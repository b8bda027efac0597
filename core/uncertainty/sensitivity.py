"""The sensitivity studies of seed 003 §3 (Figs 3–5) as plottable arrays.

Each study varies one thing and propagates 003's model (:mod:`core.uncertainty.angles`) by
Monte Carlo and by GUM at every value:

* :func:`direction_study` — 003 Fig 4: the 156 combinations of elevation −29° … 29°
  (13 values) and azimuth 5° … 335° (12 values, every 30°);
* :func:`head_speed_study` — Fig 5(b), the head's angular velocity ω;
* :func:`timer_study` — Fig 5(c), the standard uncertainty of all four times;
* :func:`internal_angle_study` — Fig 5(d), the standard uncertainty of all four internal
  angles;
* :func:`speed_revolutions_study` — Fig 5(a), revolutions per head-speed count (α3 = 2πk);
* :func:`revolutions_averaged_study` — revolutions averaged per reading, as the capture
  averages (003 §6, Fig 10(a) shows the measured counterpart);
* :func:`convergence_study` — Fig 3, the Monte Carlo's own convergence with the trials.

The 1-D studies look at one target, by default azimuth 185°, elevation 0° (a point of the
156-combination grid; 003 does not say which it used). :func:`fit_power_law` fits
``y = a x^k`` (003 §3 on Fig 5(c)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import InputError
from core.uncertainty.angles import (
    DEFAULT_TRIALS,
    AngleModelInputs,
    angle_uncertainty,
    gum_angles,
    monte_carlo_angles,
)

DEG = np.pi / 180
#: 003 Fig 4's grid: 13 elevations from −29° to 29° and 12 azimuths from 5° to 335°.
PAPER_ELEVATIONS = np.linspace(-29.0, 29.0, 13) * DEG
PAPER_AZIMUTHS = np.arange(5.0, 336.0, 30.0) * DEG
#: The target of the 1-D studies (003 azimuth, elevation), rad.
DEFAULT_TARGET = (185.0 * DEG, 0.0)
#: Default ranges of the 1-D studies.
DEFAULT_OMEGAS = np.linspace(50.0, 1000.0, 20)  # rad/s
DEFAULT_TIMER_SIGMAS = np.logspace(-12, -6, 25)  # s
DEFAULT_INTERNAL_SIGMAS = np.logspace(-9, -3, 25)  # rad
DEFAULT_SPEED_REVOLUTIONS = tuple(range(1, 11))


@dataclass(frozen=True, eq=False)
class DirectionStudy:
    """Uncertainty over a grid of target directions (003 Fig 4).

    Attributes:
        azimuths: (A,) 003 azimuths, rad; elevations: (E,) rad.
        monte_carlo_std, gum_std: (E, A, 2) standard uncertainties of (azimuth, elevation),
            rad; monte_carlo_expanded, gum_expanded: the same at 95 %.
        agrees: (E, A, 2) GUM and Monte Carlo agree (see :func:`~core.uncertainty.angles.compare`).
        message: the comparison's verdict.
        trials: Monte Carlo trials; inputs: the assumptions.
    """

    azimuths: np.ndarray
    elevations: np.ndarray
    monte_carlo_std: np.ndarray
    gum_std: np.ndarray
    monte_carlo_expanded: np.ndarray
    gum_expanded: np.ndarray
    agrees: np.ndarray
    message: str
    trials: int
    inputs: AngleModelInputs


@dataclass(frozen=True, eq=False)
class SensitivityStudy:
    """Uncertainty of one target's azimuth and elevation as one parameter varies.

    Attributes:
        parameter: what varies (e.g. "head angular velocity ω"); unit: its unit.
        values: (n,) the parameter's values.
        azimuth, elevation: the target (003 azimuth), rad.
        monte_carlo_std, gum_std: (n, 2) standard uncertainties of (azimuth, elevation), rad.
        monte_carlo_expanded, gum_expanded: (n, 2) at 95 %.
        agrees: (n, 2) GUM and Monte Carlo agree.
        trials: Monte Carlo trials per value; inputs: the assumptions the others keep.
    """

    parameter: str
    unit: str
    values: np.ndarray
    azimuth: float
    elevation: float
    monte_carlo_std: np.ndarray
    gum_std: np.ndarray
    monte_carlo_expanded: np.ndarray
    gum_expanded: np.ndarray
    agrees: np.ndarray
    trials: int
    inputs: AngleModelInputs


@dataclass(frozen=True)
class PowerLaw:
    """``y = coefficient × x^exponent`` fitted in log–log space; ``log_rms`` is the RMS of
    the natural-log residuals (0.01 ≈ 1 % scatter about the line)."""

    coefficient: float
    exponent: float
    log_rms: float

    def __call__(self, x):
        return self.coefficient * np.asarray(x, dtype=float) ** self.exponent


def _generator(rng):
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def direction_study(
    inputs: AngleModelInputs | None = None,
    azimuths=PAPER_AZIMUTHS,
    elevations=PAPER_ELEVATIONS,
    *,
    trials: int = DEFAULT_TRIALS,
    rng=0,
) -> DirectionStudy:
    """003 Fig 4: Monte Carlo and GUM over every (elevation, azimuth) combination."""
    inputs = AngleModelInputs() if inputs is None else inputs
    az = np.asarray(azimuths, dtype=float).ravel()
    el = np.asarray(elevations, dtype=float).ravel()
    A, E = np.meshgrid(az, el)
    result = angle_uncertainty(inputs, A, E, trials=trials, rng=rng)
    return DirectionStudy(
        az,
        el,
        result.monte_carlo.std,
        result.gum.std,
        result.monte_carlo.expanded,
        result.gum.expanded,
        result.agrees,
        result.message,
        trials,
        inputs,
    )


def _study(parameter, unit, values, make_inputs, target, trials, rng) -> SensitivityStudy:
    values = np.asarray(values, dtype=float).ravel()
    if values.size == 0:
        raise InputError(f"No values were given for the {parameter} study.")
    azimuth, elevation = target
    gen = _generator(rng)
    rows = []
    base = None
    for value in values:
        inputs = make_inputs(value)
        base = inputs if base is None else base
        r = angle_uncertainty(inputs, azimuth, elevation, trials=trials, rng=gen)
        rows.append(
            (r.monte_carlo.std, r.gum.std, r.monte_carlo.expanded, r.gum.expanded, r.agrees)
        )
    mc_std, gum_std, mc_u, gum_u, agrees = (np.array(col) for col in zip(*rows, strict=True))
    return SensitivityStudy(
        parameter,
        unit,
        values,
        float(azimuth),
        float(elevation),
        mc_std,
        gum_std,
        mc_u,
        gum_u,
        agrees,
        trials,
        base,
    )


def head_speed_study(
    inputs: AngleModelInputs | None = None,
    omegas=DEFAULT_OMEGAS,
    *,
    target=DEFAULT_TARGET,
    trials: int = DEFAULT_TRIALS,
    rng=0,
) -> SensitivityStudy:
    """003 Fig 5(b): uncertainty against the head's angular velocity ω (rad/s)."""
    inputs = AngleModelInputs() if inputs is None else inputs
    return _study(
        "head angular velocity ω",
        "rad/s",
        omegas,
        lambda w: inputs.replace(omega=w),
        target,
        trials,
        rng,
    )


def timer_study(
    inputs: AngleModelInputs | None = None,
    sigmas=DEFAULT_TIMER_SIGMAS,
    *,
    target=DEFAULT_TARGET,
    trials: int = DEFAULT_TRIALS,
    rng=0,
) -> SensitivityStudy:
    """003 Fig 5(c): uncertainty against the standard uncertainty of t0 … t3 (s)."""
    inputs = AngleModelInputs() if inputs is None else inputs
    return _study(
        "timer standard uncertainty", "s", sigmas, inputs.with_timer_sigma, target, trials, rng
    )


def internal_angle_study(
    inputs: AngleModelInputs | None = None,
    sigmas=DEFAULT_INTERNAL_SIGMAS,
    *,
    target=DEFAULT_TARGET,
    trials: int = DEFAULT_TRIALS,
    rng=0,
) -> SensitivityStudy:
    """003 Fig 5(d): uncertainty against the standard uncertainty of α0 … α3 (rad)."""
    inputs = AngleModelInputs() if inputs is None else inputs
    return _study(
        "internal-angle standard uncertainty",
        "rad",
        sigmas,
        inputs.with_internal_sigma,
        target,
        trials,
        rng,
    )


def speed_revolutions_study(
    inputs: AngleModelInputs | None = None,
    counts=DEFAULT_SPEED_REVOLUTIONS,
    *,
    target=DEFAULT_TARGET,
    trials: int = DEFAULT_TRIALS,
    rng=0,
) -> SensitivityStudy:
    """003 Fig 5(a): uncertainty against the revolutions per head-speed count (α3 = 2πk)."""
    inputs = AngleModelInputs() if inputs is None else inputs
    return _study(
        "revolutions per head-speed count",
        "revolutions",
        counts,
        lambda k: inputs.replace(speed_revolutions=int(k)),
        target,
        trials,
        rng,
    )


def revolutions_averaged_study(
    inputs: AngleModelInputs | None = None,
    counts=(1, 2, 5, 10, 20, 50, 100, 200),
    *,
    target=DEFAULT_TARGET,
    trials: int = DEFAULT_TRIALS,
    rng=0,
) -> SensitivityStudy:
    """Uncertainty against the revolutions averaged per reading: timing averages out as
    1/√N, the internal angles stay (the floor)."""
    inputs = AngleModelInputs() if inputs is None else inputs
    return _study(
        "revolutions averaged per reading",
        "revolutions",
        counts,
        lambda n: inputs.replace(revolutions=int(n)),
        target,
        trials,
        rng,
    )


@dataclass(frozen=True, eq=False)
class ConvergenceStudy:
    """003 Fig 3: the Monte Carlo's estimate against its number of trials.

    Attributes:
        trials: (n,) trial counts; std: (n, 2) Monte Carlo standard uncertainties of
            (azimuth, elevation) with that many trials; gum_std: (2,) the first-order value
            they converge to (the model is linear at 003's inputs); relative_error: (n, 2)
            |std − gum| / gum.
    """

    trials: np.ndarray
    std: np.ndarray
    gum_std: np.ndarray
    relative_error: np.ndarray
    azimuth: float
    elevation: float


def convergence_study(
    inputs: AngleModelInputs | None = None,
    trial_counts=(10, 30, 100, 300, 1000, 3000, 10_000, 30_000, 100_000),
    *,
    target=DEFAULT_TARGET,
    rng=0,
) -> ConvergenceStudy:
    """003 Fig 3: how the Monte Carlo standard uncertainty settles with the trials."""
    inputs = AngleModelInputs() if inputs is None else inputs
    gen = _generator(rng)
    counts = np.asarray(trial_counts, dtype=int).ravel()
    azimuth, elevation = target
    std = np.array(
        [monte_carlo_angles(inputs, azimuth, elevation, trials=int(n), rng=gen).std for n in counts]
    )
    gum = gum_angles(inputs, azimuth, elevation).std
    return ConvergenceStudy(
        counts, std, gum, np.abs(std - gum) / gum, float(azimuth), float(elevation)
    )


def fit_power_law(x, y, *, minimum: float | None = None, maximum: float | None = None) -> PowerLaw:
    """Least-squares fit of ``log y = log a + k log x`` over ``minimum ≤ x ≤ maximum``."""
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise InputError(f"x and y must have the same length; got {x.size} and {y.size}.")
    keep = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    if minimum is not None:
        keep &= x >= minimum
    if maximum is not None:
        keep &= x <= maximum
    if keep.sum() < 2:
        raise InputError("A power-law fit needs at least two positive points in the range.")
    lx, ly = np.log(x[keep]), np.log(y[keep])
    k, log_a = np.polyfit(lx, ly, 1)
    residual = ly - (log_a + k * lx)
    return PowerLaw(float(np.exp(log_a)), float(k), float(np.sqrt(np.mean(residual**2))))
