"""One transmitter station: from averaged scan angles to the array's pose (resection), the
probe tip (probe calibration) and a measured point (posture sets, the posture advisor).
"""
