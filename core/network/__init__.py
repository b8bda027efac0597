"""Multi-transmitter networks (seed 001): intersection, robust positioning, calibration.

Positioning: :func:`intersect` (001 eqs 15/21 as the start, angle-domain maximum likelihood,
IGG or Huber reweighting; vectorized over receivers × epochs) and
:func:`predict_covariance` (the intersection covariance a station layout will give).

Calibration: describe the set-up with :func:`network_problem`, ask
:func:`check_determinacy` whether it is determined, and solve it with
:func:`calibrate_network` (least squares with a sparse analytic Jacobian, or 001's PSO).
"""

from core.network.calibration import (
    NetworkCalibration,
    PositioningCheck,
    UnderdeterminedNetworkError,
    calibrate_network,
    network_problem,
)
from core.network.determinacy import Determinacy, check_determinacy
from core.network.initial import initial_estimate
from core.network.intersection import IntersectionResult, intersect, predict_covariance
from core.network.model import DistanceConstraint, KnownPoint, NetworkProblem, NetworkState
from core.network.pso import SwarmResult, SwarmSettings, particle_swarm
from core.network.stations import Station
from core.stats.robust import HUBER, IGG, RobustWeights

__all__ = [
    "HUBER",
    "IGG",
    "Determinacy",
    "DistanceConstraint",
    "IntersectionResult",
    "KnownPoint",
    "NetworkCalibration",
    "NetworkProblem",
    "NetworkState",
    "PositioningCheck",
    "RobustWeights",
    "Station",
    "SwarmResult",
    "SwarmSettings",
    "UnderdeterminedNetworkError",
    "calibrate_network",
    "check_determinacy",
    "initial_estimate",
    "intersect",
    "network_problem",
    "particle_swarm",
    "predict_covariance",
]
