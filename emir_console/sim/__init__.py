"""Simulated eMIR robots: firmware, drive dynamics, Sharp IR rangers, a world, serving.

The pure model (``model``, ``sensors``, ``firmware``, ``world``) runs on a
virtual clock; ``server`` serves a world in real time on TCP or pty endpoints,
so the console talks to simulated robots through the same link code as to
real ones.
"""

from emir_console.robots import ROBOT_COLOURS
from emir_console.sim.firmware import Firmware
from emir_console.sim.model import Pose, RobotParams
from emir_console.sim.sensors import OUT_OF_RANGE_CM, SensorLayout, SensorSpec, SharpParams
from emir_console.sim.world import FormationTruth, World, WorldConfig

__all__ = [
    "OUT_OF_RANGE_CM",
    "ROBOT_COLOURS",
    "Firmware",
    "FormationTruth",
    "Pose",
    "RobotParams",
    "SensorLayout",
    "SensorSpec",
    "SharpParams",
    "World",
    "WorldConfig",
]
