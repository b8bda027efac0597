"""Uncertainty analysis and set-up planning (seed 003 for the angles, seed 001 for the maps).

* :mod:`core.uncertainty.angles` — 003's angle model: Monte Carlo and GUM propagation of the
  timing and internal-angle uncertainties to azimuth and elevation, compared;
* :mod:`core.uncertainty.sensitivity` — 003 §3's sensitivity studies as plottable arrays;
* :mod:`core.uncertainty.coverage` — the 95 % figures from a covariance;
* :mod:`core.uncertainty.points` — predicted probe (resection, with the receiver array's
  calibration uncertainty) and receiver (network) uncertainty, with Monte Carlo checks;
* :mod:`core.uncertainty.maps` — those over planes and boxes of a working volume;
* :mod:`core.uncertainty.planning` — "expect ± x mm (95 %)" and the best placement.

See ``docs/uncertainty.md``.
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
from core.uncertainty.coverage import (
    coordinate_expanded,
    ellipsoid,
    mean_radial_error,
    radial_probability,
    radial_quantile,
)
from core.uncertainty.maps import MapGrid, UncertaintyMap, network_map, resection_map
from core.uncertainty.planning import (
    PlacementRanking,
    PlanningAnswer,
    expect_at,
    rank_placements,
    upright_stations,
    with_added_station,
)
from core.uncertainty.points import (
    COMBINATIONS,
    AngleNoise,
    PointPrediction,
    combination_weights,
    facing_postures,
    predict_network,
    predict_resection,
    simulate_network,
    simulate_resection,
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
    "COMBINATIONS",
    "INPUT_NAMES",
    "AngleModelInputs",
    "AngleNoise",
    "AngleUncertainty",
    "ConvergenceStudy",
    "DirectionStudy",
    "GumAngles",
    "MapGrid",
    "MonteCarloAngles",
    "PlacementRanking",
    "PlanningAnswer",
    "PointPrediction",
    "PowerLaw",
    "SensitivityStudy",
    "UncertaintyMap",
    "angle_uncertainty",
    "combination_weights",
    "convergence_study",
    "coordinate_expanded",
    "direction_study",
    "ellipsoid",
    "expect_at",
    "facing_postures",
    "fit_power_law",
    "gum_angles",
    "head_speed_study",
    "internal_angle_study",
    "mean_radial_error",
    "monte_carlo_angles",
    "network_map",
    "predict_network",
    "predict_resection",
    "radial_probability",
    "radial_quantile",
    "rank_placements",
    "resection_map",
    "revolutions_averaged_study",
    "simulate_network",
    "simulate_resection",
    "speed_revolutions_study",
    "timer_study",
    "upright_stations",
    "with_added_station",
]
