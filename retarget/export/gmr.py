"""A GMR-style (General Motion Retargeting) robot motion pickle.

GMR saves a dict with `fps`, `root_pos` (T, 3), `root_rot` (T, 4) as **xyzw**, `dof_pos`
(T, n), `local_body_pos` and `link_body_list`. This module only writes such files; vaic
never unpickles a file it did not write itself.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from hoidata.atomic import atomic_open
from hoidata.motion import RobotMotion
from hoidata.rotations import quat_normalize, wxyz_to_xyzw

GMR_PICKLE_PROTOCOL = 4


def gmr_dict(motion: RobotMotion) -> dict[str, Any]:
    """The dict GMR's tools read, at the motion's own frame rate."""
    return {
        "fps": float(motion.fps),
        "root_pos": np.array(motion.root_pos_w, dtype=np.float64),
        "root_rot": wxyz_to_xyzw(quat_normalize(motion.root_quat_wxyz)),
        "dof_pos": np.array(motion.joint_pos, dtype=np.float64),
        "local_body_pos": None,
        "link_body_list": list(motion.body_names),
    }


def write_gmr_pickle(motion: RobotMotion, path: str | Path) -> Path:
    """Write the GMR pickle of `motion` (protocol 4), atomically."""
    path = Path(path)
    data = gmr_dict(motion)
    with atomic_open(path, "wb") as fh:
        pickle.dump(data, fh, protocol=GMR_PICKLE_PROTOCOL)
    return path
