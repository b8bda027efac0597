"""Uncertainty analysis and set-up planning (seed 003 for the angles, seed 001 for the maps).

* :mod:`core.uncertainty.angles` — 003's angle model: Monte Carlo and GUM propagation of the
  timing and internal-angle uncertainties to azimuth and elevation, compared;
* :mod:`core.uncertainty.sensitivity` — 003 §3's sensitivity studies as plottable arrays.
"""

from core.uncertainty.angles import (
    INPUT_NAMES,
    AngleModelInputs,
    AngleUncertainty,
    GumAngles,
    MonteCarloAngles,
    angle_uncertainty,
    gum_angles,
    monte_carlo_angles,
)
from core.uncertainty.sensitivity import (
    ConvergenceStudy,
    DirectionStudy,
    PowerLaw,
    SensitivityStudy,
    convergence_study,
    direction_study,
    fit_power_law,
    head_speed_study,
    internal_angle_study,
    revolutions_averaged_study,
    speed_revolutions_study,
    timer_study,
)

__all__ = [
    "INPUT_NAMES",
    "AngleModelInputs",
    "AngleUncertainty",
    "ConvergenceStudy",
    "DirectionStudy",
    "GumAngles",
    "MonteCarloAngles",
    "PowerLaw",
    "SensitivityStudy",
    "angle_uncertainty",
    "convergence_study",
    "direction_study",
    "fit_power_law",
    "gum_angles",
    "head_speed_study",
    "internal_angle_study",
    "monte_carlo_angles",
    "revolutions_averaged_study",
    "speed_revolutions_study",
    "timer_study",
]
