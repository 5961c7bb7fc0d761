"""Tensor functions compiled ahead of time: `torch.export` then AOTInductor, called with no
guards.

`torch.compile` checks a few hundred guards before every call of a graph (the types and
values of everything the function read, tensors' shapes and strides). For the task's two
graphs per step that was 0.2-0.3 ms per call on the CPU, more than the graphs' own kernels
at 16 envs (docs/sim.md, "Benchmark"). An `AotFunction` is a pure function of a fixed list
of tensors, exported once (`torch.export`, non-strict: the Python around the tensor work
runs once, at export) and compiled by AOTInductor into a shared library; a call checks
that the tensors have the shapes, strides, dtypes and devices it was compiled for (those
that are not the very tensors of the last call: most of a task's inputs are the same
tensors every step), then runs the library.

The library is cached on disk, keyed by a hash of the exported graph (its code with the
shapes, its constants), the input metadata, torch's version and the CPU's instruction set,
so that the next process with the same task loads it in milliseconds. The cache holds only
what this package compiled on this machine; a package from elsewhere is never loaded (the
key is recomputed from the graph every time, a file is only looked up by it).
"""

from __future__ import annotations

import hashlib
import os
import platform
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from torch.utils import _pytree as pytree

from hoidata.errors import ConfigError

__all__ = ["AotFunction", "used_inputs"]

_Meta = list[tuple[torch.Size, tuple[int, ...], torch.dtype, torch.device]]


class _Wrap(torch.nn.Module):
    def __init__(self, fn: Callable[..., Any]) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, *flat: Tensor) -> Any:
        return self.fn(*flat)


def _export(fn: Callable[..., Any], example: Sequence[Tensor]) -> torch.export.ExportedProgram:
    with warnings.catch_warnings():
        # torch 2.13's export copies its own pytree specs with a deprecated isinstance
        # check (a FutureWarning per graph, about torch's code, not ours)
        warnings.filterwarnings("ignore", message=".*LeafSpec.*", category=FutureWarning)
        return torch.export.export(_Wrap(fn), tuple(example), strict=False)


def _meta(tensors: Sequence[Tensor]) -> _Meta:
    return [(t.shape, t.stride(), t.dtype, t.device) for t in tensors]


def used_inputs(fn: Callable[..., Any], example: Sequence[Tensor]) -> list[bool]:
    """Which of `fn`'s inputs its exported graph reads (`fn(*example)` traced once)."""
    ep = _export(fn, example)
    placeholders = {n.name: n for n in ep.graph.nodes if n.op == "placeholder"}
    names = ep.graph_signature.user_inputs
    return [bool(placeholders[name].users) for name in names]


def _cache_key(ep: torch.export.ExportedProgram, example: Sequence[Tensor]) -> str:
    h = hashlib.sha256()
    h.update(torch.__version__.encode())
    h.update(platform.machine().encode())
    h.update(torch.backends.cpu.get_cpu_capability().encode())
    h.update(ep.graph_module.print_readable(print_output=False).encode())
    h.update(repr(_meta(example)).encode())
    for name, c in sorted(ep.constants.items()):
        h.update(name.encode())
        if isinstance(c, Tensor):
            h.update(repr((c.shape, c.dtype)).encode())
            h.update(c.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:24]


class AotFunction:
    """`fn(*tensors)` compiled ahead of time (module doc); call it with tensors of the
    example's shapes, strides, dtypes and devices, in the same order.

    - `fn`: a pure function of its tensor arguments (what else it reads is baked in as
      constants at export), returning a pytree (tuple, NamedTuple, dict) of tensors.
    - `example`: one set of inputs, the shapes every call must have.
    - `cache_dir`: where the compiled package is kept (`<name>-<key>.pt2`).
    """

    def __init__(
        self,
        fn: Callable[..., Any],
        example: Sequence[Tensor],
        *,
        cache_dir: Path,
        name: str,
    ) -> None:
        self.name = name
        self._meta = _meta(example)
        spec: list[pytree.TreeSpec] = []

        def flat_fn(*tensors: Tensor) -> tuple[Tensor, ...]:
            # the graph returns its leaves; the structure (a NamedTuple, say) stays here
            leaves, out_spec = pytree.tree_flatten(fn(*tensors))
            spec[:] = [out_spec]
            return tuple(leaves)

        ep = _export(flat_fn, example)
        self._out_spec = spec[0]
        key = _cache_key(ep, example)
        path = Path(cache_dir) / f"{name}-{key}.pt2"
        self.compiled = not path.is_file()
        """True when this process compiled the package (False: loaded from the cache)."""
        if self.compiled:
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".pt2", dir=path.parent)
            os.close(fd)
            try:
                torch._inductor.aoti_compile_and_package(ep, package_path=tmp)
                os.replace(tmp, path)  # whole or not at all (another process may race)
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        self.path = path
        """The compiled package."""
        self._last: tuple[Tensor | None, ...] = (None,) * len(self._meta)
        self._run = torch._inductor.aoti_load_package(str(path)).loader.boxed_run

    def __call__(self, *tensors: Tensor) -> Any:
        if len(tensors) != len(self._meta):
            raise ConfigError(self._mismatch(tensors))
        # the library reads its inputs as it was compiled for them (no checks of its own):
        # each input that is not the very tensor of the last call is checked here
        last, meta = self._last, self._meta
        for i, t in enumerate(tensors):
            if t is not last[i] and (t.shape, t.stride(), t.dtype, t.device) != meta[i]:
                raise ConfigError(self._mismatch(tensors))
        self._last = tensors
        return self._out_spec.unflatten(self._run(list(tensors)))

    def _mismatch(self, tensors: Sequence[Tensor]) -> str:
        got = _meta(tensors)
        if len(got) != len(self._meta):
            return f"{self.name}: {len(got)} tensors given, compiled for {len(self._meta)}"
        for i, (g, want) in enumerate(zip(got, self._meta, strict=True)):
            if g != want:
                fields = "shape, stride, dtype, device"
                return (
                    f"{self.name}: input {i} has ({fields}) {g}, compiled for {want}; "
                    "inputs of an ahead-of-time compiled graph keep their shapes"
                )
        return f"{self.name}: inputs differ from those it was compiled for"
