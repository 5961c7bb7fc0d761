"""`hoidata.aot`: the kernels compiled ahead of time compute what numba's JIT computes,
bit for bit, on every call the pipeline makes on the shared clip; calls off the compiled
signature and failed builds fall back to the JIT; a process that retargets with them
never imports numba."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hoidata.aot import KernelSet, _argument_check, kernel_mode
from hoidata.errors import ConfigError
from hoidata.kernels import KERNELS as HOIDATA_KERNELS
from retarget.kernels import KERNELS as RETARGET_KERNELS
from tests.conftest import OMOMO_DIR, REPO

_INTEGRATE = "float64[:, ::1](float64[:, ::1], float64[:, ::1])"


def _compiled_or_skip(kernels: KernelSet) -> None:
    getattr(kernels, next(iter(kernels.signatures)))  # load (build where needed)
    if not kernels.status.startswith("compiled"):
        pytest.skip(f"no ahead-of-time build on this machine: {kernels.status}")


def _recorded_calls(sets: tuple[KernelSet, ...], run) -> dict[str, dict[str, list[tuple]]]:
    """The arguments of the first calls of each kernel of `sets` while `run()` runs, by
    module and kernel (deep copies, taken before the call: kernels write into their
    arguments)."""
    calls: dict[str, dict[str, list[tuple]]] = {k.module: {} for k in sets}
    saved = [(k, name, getattr(k, name)) for k in sets for name in k.signatures]

    def recorder(fn, seen: list):
        def record(*args):
            if len(seen) < 3:
                seen.append(copy.deepcopy(args))
            return fn(*args)

        return record

    for kernels, name, fn in saved:
        setattr(kernels, name, recorder(fn, calls[kernels.module].setdefault(name, [])))
    try:
        run()
    finally:
        for kernels, name, fn in saved:
            setattr(kernels, name, fn)
    return {m: {n: c for n, c in by.items() if c} for m, by in calls.items()}


def _same(a, b) -> bool:
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    return a == b or (a != a and b != b)


@pytest.mark.slow
def test_compiled_kernels_compute_what_the_jit_computes(omomo_clip, monkeypatch):
    """Every kernel the pipeline calls on the shared clip (the solver, the targets, the
    object's exact distances, the plane-only object penalty too (with LAPACK's banded solve,
    `hoidata.cband`'s fallback), and the settle check's
    capsule distances, which the box at half its size needs; the report's support
    polygon): the compiled module's
    result and the arguments it writes into equal numba's JIT's bit for bit, and none of
    the pipeline's calls falls back to the JIT."""
    import dataclasses
    import importlib

    from hoidata import cband
    from retarget.config import RetargetConfig, SolverConfig
    from retarget.pipeline import retarget_clip
    from retarget.quality import compute_quality

    for kernels in (HOIDATA_KERNELS, RETARGET_KERNELS):
        _compiled_or_skip(kernels)
    before = {k: dict(k.jit_calls) for k in (HOIDATA_KERNELS, RETARGET_KERNELS)}
    plane_only = dataclasses.replace(SolverConfig(), exact_object_distance=False)

    def run():
        result = retarget_clip(omomo_clip, RetargetConfig())
        with monkeypatch.context() as m:  # LAPACK's banded solve (its band's assembly)
            m.setattr(cband, "_LIB", False)
            retarget_clip(omomo_clip, RetargetConfig(batch=plane_only))
        retarget_clip(omomo_clip, RetargetConfig(object_scale=0.5))
        # the report's kernels (the support polygon's exact hull distance)
        compute_quality(
            result.scene, result.motion, human_hand_dist_m=result.targets.human_wrist_dist_m
        )

    calls = _recorded_calls((HOIDATA_KERNELS, RETARGET_KERNELS), run)
    for kernels in (HOIDATA_KERNELS, RETARGET_KERNELS):
        assert kernels.jit_calls == before[kernels], kernels.module
        jit = importlib.import_module(kernels.module)
        assert set(calls[kernels.module]) == set(kernels.signatures), kernels.module
        for name, recorded in calls[kernels.module].items():
            for args in recorded:
                a_args, j_args = copy.deepcopy(args), copy.deepcopy(args)
                a_out = getattr(kernels, name)(*a_args)
                j_out = getattr(jit, name)(*j_args)
                if name == "hull_near_samples":  # rows past the count are not written
                    a_out = (a_out[0], *(x[: a_out[0]] for x in a_out[1:]))
                    j_out = (j_out[0], *(x[: j_out[0]] for x in j_out[1:]))
                assert _same(a_out, j_out), name
                assert _same(tuple(a_args), tuple(j_args)), name


def test_arguments_off_the_signature_run_under_the_jit():
    """A strided, float32 or read-only array is not what the compiled module reads: such
    a call runs under the JIT, with the JIT's result (no crash, no misread memory)."""
    from hoidata import _kernels

    _compiled_or_skip(HOIDATA_KERNELS)
    rng = np.random.default_rng(0)
    q = rng.random((40, 3))
    tris, normals, offsets = rng.random((8, 3, 3)), rng.random((8, 3)), rng.random(8)
    start = HOIDATA_KERNELS.jit_calls.get("hull_closest_points", 0)
    readonly = q.copy()
    readonly.flags.writeable = False
    for odd in (q[::2], q.astype(np.float32), readonly):
        got = HOIDATA_KERNELS.hull_closest_points(odd, tris, normals, offsets)
        want = _kernels.hull_closest_points(odd, tris, normals, offsets)
        assert _same(tuple(got), tuple(want))
    assert HOIDATA_KERNELS.jit_calls["hull_closest_points"] == start + 3
    exact = HOIDATA_KERNELS.hull_closest_points(q, tris, normals, offsets)
    assert _same(tuple(exact), tuple(_kernels.hull_closest_points(q, tris, normals, offsets)))
    assert HOIDATA_KERNELS.jit_calls["hull_closest_points"] == start + 3


def test_the_argument_check_reads_the_signature():
    check = _argument_check("Tuple((int64, float64[::1]))(float64[:, :, ::1], int64[::1], float64)")
    a3, i1 = np.zeros((2, 3, 4)), np.zeros(3, dtype=np.int64)
    assert check((a3, i1, 0.5)) and check((a3, i1, 2))
    assert not check((a3, i1))  # too few
    assert not check((a3[:, :, ::2], i1, 0.5))  # strided where ::1 is asked
    assert not check((a3, i1.astype(np.int32), 0.5))  # another dtype
    assert not check((a3[0], i1, 0.5))  # another number of dimensions
    assert not check((a3, i1, "0.5")) and not check((a3, i1, True))
    assert _argument_check("none(float64[:, :])")((np.zeros((4, 4))[:, ::2],))  # any layout


def test_a_failed_build_is_recorded_once_and_the_jit_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("VAIC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("VAIC_KERNELS", raising=False)
    attempts = []

    def failing_build(self, path):
        attempts.append(path)
        raise RuntimeError("no C compiler here")

    monkeypatch.setattr(KernelSet, "_build", failing_build)
    kernels = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    with pytest.warns(RuntimeWarning, match="numba's JIT.*no C compiler here.*delete it"):
        integrate = kernels.integrate
    q, dq = np.zeros((2, 36)), np.zeros((2, 35))
    q[:, 3] = 1.0
    assert np.array_equal(integrate(q, dq), q)
    assert kernels.status.startswith("JIT (the build failed")
    failed = kernels.path().with_name(kernels.path().name + ".failed")
    assert "no C compiler here" in failed.read_text()
    again = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    with pytest.warns(RuntimeWarning, match=f"failed before.*{failed.name}; delete it"):
        again.integrate  # noqa: B018  (not retried, and the warning names the record)
    assert len(attempts) == 1 and again.status.startswith("JIT (the build failed before")


def test_an_unwritable_cache_builds_nothing_and_the_jit_runs(tmp_path, monkeypatch):
    """A cache that cannot be written (here a file where its folder would be): no build
    is tried (nothing imported, nothing compiled), one warning says why."""
    blocker = tmp_path / "cache"
    blocker.write_text("a file, not a folder")
    monkeypatch.setenv("VAIC_CACHE_DIR", str(blocker))
    monkeypatch.delenv("VAIC_KERNELS", raising=False)
    monkeypatch.setattr(KernelSet, "_build", lambda self, path: pytest.fail("built"))
    kernels = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    from hoidata import _kernels

    with pytest.warns(RuntimeWarning, match="the cache cannot be written"):
        assert kernels.integrate is _kernels.integrate


def test_the_mode_and_the_kernel_names_are_checked(monkeypatch, tmp_path):
    monkeypatch.setenv("VAIC_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("VAIC_KERNELS", "jit")
    kernels = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    from hoidata import _kernels

    assert kernels.integrate is _kernels.integrate and kernels.status == "JIT (VAIC_KERNELS=jit)"
    assert not any(tmp_path.iterdir())  # nothing built
    with pytest.raises(AttributeError, match="no kernel 'integrat'; kernels: integrate"):
        kernels.integrat  # noqa: B018
    monkeypatch.setenv("VAIC_KERNELS", "fast")
    with pytest.raises(ConfigError, match="VAIC_KERNELS='fast': expected one of aot, jit"):
        kernel_mode()


@pytest.mark.slow
def test_a_build_is_made_once_per_key_and_loaded(tmp_path, monkeypatch):
    """A set builds its module into the cache on first use (nothing half-written left
    beside it), later sets of the same key load it without building, and another
    signature is another key."""
    monkeypatch.setenv("VAIC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("VAIC_KERNELS", raising=False)
    first = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    q, dq = np.zeros((3, 36)), np.full((3, 35), 0.1)
    q[:, 3] = 1.0
    from hoidata import _kernels

    assert np.array_equal(first.integrate(q, dq), _kernels.integrate(q, dq))
    if not first.status.startswith("compiled"):
        pytest.skip(f"no ahead-of-time build on this machine: {first.status}")
    built = sorted(p.name for p in (tmp_path / "kernels").iterdir())
    assert built == [first.path().name]
    assert not (first.path().stat().st_mode & 0o022)  # loadable (`_not_ours`) under any umask
    builds = []
    monkeypatch.setattr(KernelSet, "_build", lambda self, path: builds.append(path))
    second = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    assert np.array_equal(second.integrate(q, dq), _kernels.integrate(q, dq))
    assert not builds and second.status.startswith("compiled")
    other = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE.replace("::1", ":")})
    assert other.key() != first.key()


@pytest.mark.slow
def test_retargeting_with_compiled_kernels_never_imports_numba(tmp_path):
    """`vaic retarget` on the shared clip, kernels compiled: numba is never imported (nor
    MuJoCo's OpenGL context), and the motion is the JIT's, bit for bit."""
    for kernels in (HOIDATA_KERNELS, RETARGET_KERNELS):
        _compiled_or_skip(kernels)  # built into this environment's cache
    script = textwrap.dedent(
        f"""
        import sys
        from vaic.cli import main
        code = main(["retarget", {str(OMOMO_DIR)!r}, "--out", sys.argv[1], "--no-progress"])
        print("numba" in sys.modules, code)
        assert "mujoco.glfw" not in sys.modules  # MUJOCO_GL=disable: no OpenGL context
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("VAIC_KERNELS", "MUJOCO_GL")}
    out = {}
    for mode in ("aot", "jit"):
        env["VAIC_KERNELS"] = mode
        run = subprocess.run(
            [sys.executable, "-c", script, str(tmp_path / mode)],
            cwd=REPO, env=env, capture_output=True, text=True, check=True,
        )  # fmt: skip
        out[mode] = run.stdout.split()[-2:]
    assert out == {"aot": ["False", "0"], "jit": ["True", "0"]}
    a = np.load(tmp_path / "aot" / "sub3_largebox_003.npz")
    j = np.load(tmp_path / "jit" / "sub3_largebox_003.npz")
    for key in a.files:
        assert np.array_equal(a[key], j[key]), key


def test_the_key_changes_with_the_source(tmp_path, monkeypatch):
    kernels = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    key = kernels.key()
    assert key == KernelSet("hoidata._kernels", {"integrate": _INTEGRATE}).key()
    assert kernels._source("hoidata._kernels").startswith(b'"""')  # the module's file
    assert kernels.key() is key  # computed once
    monkeypatch.setattr(KernelSet, "_source", lambda self, module: b"# another source")
    assert KernelSet("hoidata._kernels", {"integrate": _INTEGRATE}).key() != key


def test_a_module_others_could_have_written_is_not_loaded(tmp_path, monkeypatch):
    """A compiled module runs as code: one in a folder writable by others (a shared
    VAIC_CACHE_DIR) is not loaded, with a warning, and the JIT runs."""
    monkeypatch.setenv("VAIC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("VAIC_KERNELS", raising=False)
    kernels = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    path = kernels.path()
    path.parent.mkdir(parents=True)
    path.write_bytes(b"\x7fELF planted")  # never executed
    path.parent.chmod(0o777)
    from hoidata import _kernels

    with pytest.warns(RuntimeWarning, match="writable by its group or by others"):
        assert kernels.integrate is _kernels.integrate
    assert kernels.status.startswith("JIT (not loading")
    path.parent.chmod(0o755)
    path.chmod(0o666)
    again = KernelSet("hoidata._kernels", {"integrate": _INTEGRATE})
    with pytest.warns(RuntimeWarning, match="writable by its group or by others"):
        assert again.integrate is _kernels.integrate
