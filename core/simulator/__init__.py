"""The simulated receiver front end (`fieldcal simulate-device`) and the line it speaks on: a
pseudo-terminal or a TCP port.
"""

from core.simulator.device import SimulatedDevice, SimulatedScene, demo_scene

__all__ = ["SimulatedDevice", "SimulatedScene", "demo_scene"]
