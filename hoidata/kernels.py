"""The kernels of `hoidata._kernels` as the pipeline calls them: compiled ahead of time
(`hoidata.aot`), so that a process that only loads them never imports numba."""

from __future__ import annotations

from hoidata.aot import KernelSet

_F1, _F2, _F3, _F4 = (
    "float64[::1]",
    "float64[:, ::1]",
    "float64[:, :, ::1]",
    "float64[:, :, :, ::1]",
)
_I1, _I2 = "int64[::1]", "int64[:, ::1]"

KERNELS = KernelSet(
    "hoidata._kernels",
    {
        "forward_kinematics": f"Tuple(({_F3}, {_F4}, {_F3}, {_F3}))"
        f"({_F2}, {_I1}, {_F2}, {_F3}, {_I1}, {_F2}, {_F2}, {_F1})",
        "integrate": f"{_F2}({_F2}, {_F2})",
        "hull_closest_points": f"Tuple(({_F2}, {_F1}, {_F2}))({_F2}, {_F3}, {_F2}, {_F1})",
        "hull_near_samples": f"Tuple((int64, {_I1}, {_I1}, {_F2}, {_F1}, {_F2}, {_I1}, {_F1}))"
        f"({_F3}, {_F3}, {_F1}, {_F1}, {_F1}, float64, {_F2}, {_F3}, {_F1}, {_F2}, {_F1}, "
        f"{_F3}, {_F2}, {_F1}, float64)",
        "segment_hull_distance": f"{_F1}({_F2}, {_F2}, {_F2}, {_F3}, {_F3}, {_F2}, {_F1}, int64)",
        "planar_hull_distance": f"{_F1}({_F3}, {_I2}, {_F2})",
    },
)
"""Attribute access gives a kernel: `KERNELS.forward_kinematics(...)`."""
