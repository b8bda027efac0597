"""Multi-transmitter networks (seed 001): intersection, robust positioning, calibration."""

from core.network.intersection import IntersectionResult, intersect, predict_covariance
from core.network.robust import HUBER, IGG, RobustWeights
from core.network.stations import Station

__all__ = [
    "HUBER",
    "IGG",
    "IntersectionResult",
    "RobustWeights",
    "Station",
    "intersect",
    "predict_covariance",
]
