"""`sim.aot.AotFunction`: an exported, ahead-of-time compiled function computes what the
function computes, keeps its output structure, is cached by its graph, and refuses inputs
of other shapes with an error that names the input."""

from __future__ import annotations

from typing import NamedTuple

import pytest
import torch

from hoidata.errors import ConfigError
from sim.aot import AotFunction, used_inputs

pytestmark = pytest.mark.slow


class _Out(NamedTuple):
    total: torch.Tensor
    parts: dict[str, torch.Tensor]


def _fn(x: torch.Tensor, w: torch.Tensor, unused: torch.Tensor) -> _Out:
    y = torch.tanh(x @ w)
    return _Out(total=y.sum(-1), parts={"y": y, "n": (y > 0).sum(-1)})


def test_aot_function_matches_eager_and_is_cached(tmp_path):
    g = torch.Generator().manual_seed(0)
    x, w, u = torch.randn(4, 3, generator=g), torch.randn(3, 5, generator=g), torch.zeros(2)
    assert used_inputs(_fn, (x, w, u)) == [True, True, False]
    f = AotFunction(_fn, (x, w, u), cache_dir=tmp_path, name="tiny")
    assert f.compiled and f.path.is_file() and f.path.parent == tmp_path
    x2 = torch.randn(4, 3, generator=g)  # new values, same shapes
    got, want = f(x2, w, u), _fn(x2, w, u)
    assert isinstance(got, _Out)
    torch.testing.assert_close(got.total, want.total)
    torch.testing.assert_close(got.parts["y"], want.parts["y"])
    assert torch.equal(got.parts["n"], want.parts["n"])
    # the same graph: loaded, not compiled; another graph: another package
    again = AotFunction(_fn, (x2, w, u), cache_dir=tmp_path, name="tiny")
    assert not again.compiled and again.path == f.path
    other = AotFunction(
        lambda x, w, u: _fn(2 * x, w, u), (x, w, u), cache_dir=tmp_path, name="tiny"
    )
    assert other.compiled and other.path != f.path
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_aot_function_refuses_other_shapes(tmp_path):
    x, w, u = torch.randn(4, 3), torch.randn(3, 5), torch.zeros(2)
    f = AotFunction(_fn, (x, w, u), cache_dir=tmp_path, name="tiny")
    with pytest.raises(ConfigError, match=r"tiny: input 0 .*\[6, 3\].*\[4, 3\]"):
        f(torch.randn(6, 3), w, u)
    with pytest.raises(ConfigError, match=r"tiny: input 1 .*float64"):
        f(x, w.double(), u)
    with pytest.raises(ConfigError, match="2 tensors given, compiled for 3"):
        f(x, w)
    with pytest.raises(ConfigError, match="input 0"):
        f(torch.randn(3, 4).t(), w, u)  # the right shape, transposed strides
