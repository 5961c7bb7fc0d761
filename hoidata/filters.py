"""One-dimensional filters along an axis, edges extended by their nearest value.

The retargeter smooths its targets and solutions with a Gaussian and widens contact phases
with a running maximum. These are `scipy.ndimage.gaussian_filter1d` and
`maximum_filter1d` with ``mode="nearest"``, written here so that `vaic retarget` does not
import `scipy.ndimage` (about 0.1 s of its start-up). On floating-point input without NaN
they give SciPy's values: the same kernel (radius ``int(truncate * sigma + 0.5)``,
normalized by its sum) summed in the order of SciPy's symmetric correlation
(`tests/test_filters.py` compares them bit for bit on x86-64, where SciPy's loop uses no
fused multiply-add). Unlike SciPy, integer input gives float64 and the running maximum
passes NaN on.
"""

from __future__ import annotations

import numpy as np

from hoidata.errors import ConfigError


def gaussian_kernel(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """(2 r + 1,) weights of a sampled Gaussian of standard deviation `sigma` (samples),
    r = int(truncate * sigma + 0.5), summing to 1."""
    if not sigma > 0:
        raise ConfigError(f"gaussian filter: sigma must be > 0, got {sigma}")
    radius = int(truncate * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (float(sigma) * float(sigma)) * x**2)
    return phi / phi.sum()


def _check_dimensions(values: np.ndarray) -> None:
    if values.ndim == 0:
        raise ConfigError("a 1-D filter needs an array of at least one dimension, got a scalar")


def _padded(values: np.ndarray, radius: int, axis: int) -> np.ndarray:
    """values extended by `radius` copies of its first and last entry along `axis`."""
    pad = [(0, 0)] * values.ndim
    pad[axis] = (radius, radius)
    return np.pad(values, pad, mode="edge")


def gaussian_filter1d_nearest(
    values: np.ndarray, sigma: float, axis: int = -1, truncate: float = 4.0
) -> np.ndarray:
    """`values` smoothed along `axis` by a Gaussian of `sigma` samples, the edges extended
    by their nearest value (SciPy's ``mode="nearest"``). Computed in float64; returned in
    the input's floating dtype (float64 for other inputs)."""
    values = np.asarray(values)
    _check_dimensions(values)
    dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.float64
    x = values.astype(np.float64, copy=False)
    axis = axis % x.ndim
    weights = gaussian_kernel(sigma, truncate)
    radius = len(weights) // 2
    n = x.shape[axis]
    if n == 0:
        return x.astype(dtype, copy=True)
    padded = np.moveaxis(_padded(x, radius, axis), axis, 0)

    def shifted(offset: int) -> np.ndarray:  # padded rows radius + offset .. + n
        return padded[radius + offset : radius + offset + n]

    out = shifted(0) * weights[radius]
    for j in range(radius, 0, -1):  # SciPy's order: the outermost pair first
        out += (shifted(-j) + shifted(j)) * weights[radius + j]
    return np.moveaxis(out, 0, axis).astype(dtype, copy=False)


def maximum_filter1d_nearest(values: np.ndarray, size: int, axis: int = -1) -> np.ndarray:
    """The running maximum of `values` along `axis` over windows of `size` entries
    centred on each (size // 2 before it, size - 1 - size // 2 after it, as SciPy's
    default origin), the edges extended by their nearest value."""
    size = int(size)
    if size < 1:
        raise ConfigError(f"maximum filter: size must be >= 1, got {size}")
    x = np.asarray(values)
    _check_dimensions(x)
    axis = axis % x.ndim
    if x.shape[axis] == 0:
        return x.copy()
    before = size // 2
    pad = [(0, 0)] * x.ndim
    pad[axis] = (before, size - 1 - before)
    padded = np.pad(x, pad, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, size, axis=axis)
    return windows.max(axis=-1)
