"""hoidata.cband: the batched solver's banded Cholesky compiled from C, against dense
solves, LAPACK's, and its build's failure modes."""

from __future__ import annotations

import ctypes
import os
import warnings

import numpy as np
import pytest

from hoidata import cband
from hoidata.errors import ConfigError, SolverError, VaicError


@pytest.fixture(scope="module")
def lib():
    lib = cband.library()
    if not lib:
        pytest.skip(f"no compiled banded solver here: {cband.status()}")
    return lib


def _frames_system(rng, t_count: int, nv: int, accel_w: float):
    """The solver's per-frame blocks (upper triangles used: the lower ones hold noise),
    extra diagonal, and the dense matrix they make with the smoothness term."""
    jac = rng.normal(size=(t_count, 2 * nv, nv))
    full = np.einsum("tki,tkj->tij", jac, jac)
    hess = np.triu(full) + np.tril(rng.normal(size=full.shape) * 100.0, -1)
    diag = np.full((t_count, nv), 1e-2) + rng.random((t_count, nv))
    n = t_count * nv
    a = np.zeros((n, n))
    for t in range(t_count):
        a[t * nv : (t + 1) * nv, t * nv : (t + 1) * nv] = full[t] + np.diag(diag[t])
    if t_count >= 3:
        d = np.zeros((t_count - 2, t_count))
        for t in range(t_count - 2):
            d[t, t : t + 3] = (1.0, -2.0, 1.0)
        a += accel_w * np.kron(d.T @ d, np.eye(nv))
    return hess, diag, a


@pytest.mark.parametrize(
    ("t_count", "nv"), [(1, 5), (2, 3), (3, 35), (7, 35), (13, 9), (50, 35), (61, 35)]
)
def test_the_step_solves_the_solvers_system(lib, t_count, nv):
    """Frames of any count (the unknowns a multiple of the block of 8 or not), the
    smoothness term on and off: the single-precision step solves the dense system to
    float32's accuracy, as LAPACK's does, and the lower triangles are never read."""
    rng = np.random.default_rng(t_count * 100 + nv)
    for accel_w in (0.0, 0.7, 40.0):
        hess, diag, a = _frames_system(rng, t_count, nv, accel_w)
        b = rng.normal(size=t_count * nv)
        rows = cband.BandRows(lib, t_count, nv)
        got = rows.solve(hess, diag, accel_w, b.astype(np.float32))
        assert got.dtype == np.float32 and got.shape == b.shape
        # backward error: a single-precision Cholesky's residual, relative to |A| |x|
        x = got.astype(np.float64)
        residual = np.abs(a @ x - b).max()
        assert residual <= 2e-6 * np.abs(a).sum(axis=1).max() * np.abs(x).max(), residual
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=0, atol=1e-3 * np.abs(x).max())
        # again with the same buffers: nothing of the first solve is left in them
        assert np.array_equal(rows.solve(hess, diag, accel_w, b.astype(np.float32)), got)


def _rows_of(a: np.ndarray, u: int, w: int) -> np.ndarray:
    """A dense symmetric band matrix in `_band.c`'s storage: row i holds the columns
    [b, b + w), b = 8 (i // 8), of the upper triangle."""
    n = len(a)
    rows = np.zeros(((n + 7) // 8 * 8, w), dtype=np.float32)
    for i in range(n):
        for j in range(i, min(n, i + u + 1)):
            rows[i, j - (i - i % 8)] = a[i, j]
    return rows


def _call(fn, *args):
    return fn(*(a.ctypes.data if isinstance(a, np.ndarray) else a for a in args))


@pytest.mark.parametrize(("n", "u"), [(9, 2), (64, 7), (100, 8), (301, 24), (700, 70)])
def test_factor_and_solve_of_any_band(lib, n, u):
    """The factorization of any SPD band: U^T U = A on the band, U zero past it, and the
    solve with it equal to a dense solve."""
    rng = np.random.default_rng(n + u)
    a = np.zeros((n, n))
    for d in range(1, u + 1):
        i = np.arange(n - d)
        a[i, i + d] = a[i + d, i] = rng.normal(size=n - d) * 0.1
    a[np.arange(n), np.arange(n)] = 1.0 + 0.2 * u + rng.random(n)
    w = int(lib.vaic_band_width(u))
    rows = _rows_of(a, u, w)
    assert _call(lib.vaic_band_factor, rows, n, u, w) == -1
    upper = np.zeros((n, n))
    for i in range(n):
        base = i - i % 8
        stop = min(n, base + w)
        upper[i, i:stop] = rows[i, i - base : stop - base]
    assert np.abs(np.triu(upper, u + 1)).max(initial=0.0) == 0.0
    np.testing.assert_allclose(upper.T @ upper, a, atol=2e-5 * np.abs(a).max())
    b = rng.normal(size=n)
    y = np.zeros(n + w, dtype=np.float32)
    y[:n] = b
    _call(lib.vaic_band_solve, rows, n, u, w, y)
    np.testing.assert_allclose(y[:n], np.linalg.solve(a, b), atol=1e-4 * np.abs(b).max())


def test_not_positive_definite_is_a_solver_error(lib):
    rng = np.random.default_rng(5)
    hess, diag, _ = _frames_system(rng, 10, 6, 0.5)
    diag[4, 2] = -1e6  # row 4 * 6 + 2
    with pytest.raises(SolverError, match="27th leading minor") as err:
        cband.BandRows(lib, 10, 6).solve(hess, diag, 0.5, np.ones(60, dtype=np.float32))
    assert isinstance(err.value, VaicError)
    with pytest.raises(ValueError, match=r"expected hess \(10, 6, 6\)"):
        cband.BandRows(lib, 10, 6).solve(hess[:9], diag, 0.5, np.ones(60, dtype=np.float32))


def test_the_solver_steps_as_with_lapack(lib):
    """The batched solver's step with the compiled solve and with LAPACK's (its fallback):
    the same step to single precision."""
    from retarget.solver import _BandedSystem

    rng = np.random.default_rng(9)
    t_count, nv = 40, 35
    hess, diag, _ = _frames_system(rng, t_count, nv, 0.3)
    grad, vel = rng.normal(size=(t_count, nv)), rng.normal(size=(t_count - 1, nv))
    compiled = _BandedSystem(t_count, nv, 0.3)
    assert compiled.rows is not None
    step = compiled.solve(hess, diag, grad, vel)
    saved = cband._LIB
    try:
        cband._LIB = False
        fallback = _BandedSystem(t_count, nv, 0.3)
    finally:
        cband._LIB = saved
    assert fallback.rows is None
    want = fallback.solve(hess, diag, grad, vel)
    np.testing.assert_allclose(step, want, atol=1e-4 * np.abs(want).max())


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """cband with nothing loaded, its cache in tmp_path."""
    monkeypatch.setenv("VAIC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(cband.MODE_ENV, raising=False)
    monkeypatch.setattr(cband, "_LIB", None)
    monkeypatch.setattr(cband, "_STATUS", "not loaded")
    monkeypatch.setattr(cband, "_WARNED", set())
    return tmp_path


def test_builds_once_into_the_cache_and_loads_it(fresh, capfd):
    lib = cband.library()
    assert isinstance(lib, ctypes.CDLL), cband.status()
    path = cband.library_path()
    assert path.parent == fresh / "kernels" and path.is_file()
    assert "compiling the banded solver" in capfd.readouterr().err
    assert cband.status() == f"compiled ({path})"
    # another process (here: the state reset) loads the build instead of compiling
    cband._LIB = None
    assert cband.library() and "compiling" not in capfd.readouterr().err
    assert not list(path.parent.glob(".build-*"))  # no temporary file left


def test_a_failed_build_falls_back_to_lapack_and_is_not_retried(fresh, monkeypatch):
    monkeypatch.setenv("CC", str(fresh / "no-such-compiler"))
    with pytest.warns(RuntimeWarning, match="banded solves use LAPACK.*the build failed"):
        assert cband.library() is False
    failed = cband.library_path().with_name(cband.library_path().name + ".failed")
    assert failed.is_file() and "no-such-compiler" in failed.read_text()
    cband._LIB = None
    with pytest.warns(RuntimeWarning, match="failed before"):
        assert cband.library() is False
    # the solver then solves with LAPACK
    from retarget.solver import _BandedSystem

    assert _BandedSystem(5, 4, 0.1).rows is None


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="no file owners here")
def test_a_build_others_can_write_is_not_loaded(fresh):
    assert cband.library(), cband.status()
    path = cband.library_path()
    path.chmod(0o775)
    cband._LIB = None
    with pytest.warns(RuntimeWarning, match="writable by its group"):
        assert cband.library() is False


def test_lapack_mode_and_a_bad_mode(fresh, monkeypatch):
    monkeypatch.setenv(cband.MODE_ENV, "lapack")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # asked for: no warning
        assert cband.library() is False
    assert cband.status() == "LAPACK (VAIC_BANDED=lapack)"
    assert not (fresh / "kernels").exists()  # nothing built
    cband._LIB = None
    monkeypatch.setenv(cband.MODE_ENV, "fortran")
    with pytest.raises(ConfigError, match="VAIC_BANDED='fortran': expected one of c, lapack"):
        cband.library()
