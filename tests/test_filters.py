"""`hoidata.filters`: the retargeter's Gaussian and running-maximum filters give SciPy's
values bit for bit (``mode="nearest"``), along any axis, for any sigma and window size,
and refuse settings that define no filter."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from hoidata.errors import ConfigError
from hoidata.filters import gaussian_filter1d_nearest, gaussian_kernel, maximum_filter1d_nearest

_VALUES = arrays(
    np.float64,
    array_shapes(min_dims=1, max_dims=3, min_side=1, max_side=40),
    elements=st.floats(-1e3, 1e3, allow_nan=False),
)


@settings(max_examples=150, deadline=None)
@given(values=_VALUES, sigma=st.floats(0.05, 12.0), data=st.data())
def test_gaussian_is_scipys_bit_for_bit(values, sigma, data):
    axis = data.draw(st.integers(-values.ndim, values.ndim - 1))
    ours = gaussian_filter1d_nearest(values, sigma=sigma, axis=axis)
    scipys = gaussian_filter1d(values, sigma=sigma, axis=axis, mode="nearest")
    assert ours.dtype == scipys.dtype and ours.shape == scipys.shape
    assert np.array_equal(ours, scipys)


@settings(max_examples=150, deadline=None)
@given(values=_VALUES, size=st.integers(1, 60), data=st.data())
def test_maximum_is_scipys(values, size, data):
    axis = data.draw(st.integers(-values.ndim, values.ndim - 1))
    ours = maximum_filter1d_nearest(values, size=size, axis=axis)
    assert np.array_equal(ours, maximum_filter1d(values, size=size, axis=axis, mode="nearest"))


def test_the_dtype_is_kept_and_the_kernel_sums_to_one():
    x = np.linspace(0.0, 1.0, 30, dtype=np.float32) ** 2
    out = gaussian_filter1d_nearest(x, sigma=2.0)
    assert out.dtype == np.float32
    assert np.array_equal(out, gaussian_filter1d(x, sigma=2.0, mode="nearest"))
    kernel = gaussian_kernel(3.0)
    assert len(kernel) == 2 * 12 + 1 and kernel.sum() == pytest.approx(1.0)
    assert np.array_equal(kernel, kernel[::-1])
    # a constant stays constant, a step stays within its levels
    assert np.allclose(gaussian_filter1d_nearest(np.full(9, 2.5), sigma=4.0), 2.5)
    step = gaussian_filter1d_nearest(np.r_[np.zeros(20), np.ones(20)], sigma=3.0)
    assert np.all(np.diff(step) >= 0) and step.min() >= 0 and step.max() <= 1


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: gaussian_filter1d_nearest(np.ones(5), sigma=0.0), "sigma must be > 0"),
        (lambda: maximum_filter1d_nearest(np.ones(5), size=0), "size must be >= 1"),
        (lambda: gaussian_filter1d_nearest(np.float64(2.0), sigma=1.0), "got a scalar"),
        (lambda: maximum_filter1d_nearest(np.float64(2.0), size=3), "got a scalar"),
    ],
)
def test_settings_that_define_no_filter_are_refused(call, message):
    with pytest.raises(ConfigError, match=message):
        call()
