"""The kernels of `retarget._kernels` (the batched solver's) as the solver calls them:
compiled ahead of time (`hoidata.aot`), so that a process that only loads them never
imports numba."""

from __future__ import annotations

from hoidata.aot import KernelSet

_F1, _F2, _F3, _F4 = (
    "float64[::1]",
    "float64[:, ::1]",
    "float64[:, :, ::1]",
    "float64[:, :, :, ::1]",
)
_I1, _I2 = "int64[::1]", "int64[:, ::1]"
#: hess, grad, xpos, joint anchors, joint axes, chain, chain length: the rows' common head
_ROWS = f"{_F3}, {_F2}, {_F3}, {_F3}, {_F3}, {_I2}, {_I1}"

KERNELS = KernelSet(
    "retarget._kernels",
    {
        "accumulate_point_tasks": f"none({_F3}, {_F2}, {_F3}, {_F4}, {_F3}, {_F3}, {_I2}, "
        f"{_I1}, {_I1}, {_F2}, {_F3}, {_F2})",
        "accumulate_orientation_tasks": f"none({_F3}, {_F2}, {_F3}, {_I2}, {_I1}, {_I1}, "
        f"{_F3}, {_F2})",
        "accumulate_contact_rows": f"none({_ROWS}, {_I1}, {_I1}, {_F2}, {_I1}, {_F2}, {_F2}, "
        f"{_F1}, {_F1})",
        "geom_segments": f"UniTuple({_F3}, 2)({_F3}, {_F4}, {_I1}, {_F2}, {_F2})",
        "floor_rows": f"none({_ROWS}, {_F3}, {_F3}, {_I1}, {_F1}, float64)",
        "object_rows": f"none({_ROWS}, {_F3}, {_F3}, {_I1}, {_F1}, {_F1}, {_F2}, {_F3}, "
        f"{_F2}, {_F1}, {_F1}, float64, float64, float64, float64, float64)",
        "self_rows": f"float64({_ROWS}, {_F3}, {_F3}, {_I1}, {_F1}, {_F1}, {_I2}, float64, "
        "float64, float64, float64)",
        "assemble_band": f"none(float32[:, ::1], {_F3}, {_F2})",
        "orientation_errors": f"{_F3}({_F4}, {_F4}, {_I1})",
        "tangent_velocity": f"{_F2}({_F2})",
    },
)
"""Attribute access gives a kernel: `KERNELS.self_rows(...)`."""
