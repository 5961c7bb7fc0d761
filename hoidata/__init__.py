"""hoidata: the bottom layer of vaic.

Clip and motion formats, readers of real HOI mocap, rotations and frames, the robot
model, and the package's one exception base class. Nothing here imports from the
stages above (retarget, commands, sim, policy, eval, web).
"""

from hoidata.clip import REQUIRED_ROLES, ROLES, HOIClip, ObjectTrack
from hoidata.errors import ClipError, MotionError, RobotError, VaicError
from hoidata.motion import RobotMotion

__all__ = [
    "HOIClip",
    "ObjectTrack",
    "ROLES",
    "REQUIRED_ROLES",
    "RobotMotion",
    "VaicError",
    "ClipError",
    "MotionError",
    "RobotError",
]
