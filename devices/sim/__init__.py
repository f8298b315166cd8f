"""The virtual touch scene: one ground truth for every emulator (see :mod:`.scene`)."""

from devices.sim.clocks import Delivery, DeviceClock, SceneClock
from devices.sim.contact import ContactState, measure_contact
from devices.sim.geometry import Arm, ArmSurface, Placement
from devices.sim.gestures import GESTURES, LEVELS, Toucher
from devices.sim.hand import JOINT_NAMES, Hand, HandPose
from devices.sim.scene import Scene, TrialSpec

__all__ = ["GESTURES", "JOINT_NAMES", "LEVELS", "Arm", "ArmSurface", "ContactState", "Delivery",
           "DeviceClock", "Hand", "HandPose", "Placement", "Scene", "SceneClock", "Toucher",
           "TrialSpec", "measure_contact"]
