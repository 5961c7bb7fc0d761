"""hoidata.banded: LAPACK's banded SPD solve without importing scipy.linalg."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from hoidata import banded
from hoidata.errors import SolverError, VaicError


def _system(rng, n: int, u: int, dtype) -> tuple[np.ndarray, np.ndarray]:
    """An SPD matrix's upper band (u + 1, n) (diagonally dominant) and a right side."""
    ab = rng.normal(size=(u + 1, n)) * 0.1
    ab[u] = 1.0 + u * 0.2 + rng.random(n)
    for d in range(1, u + 1):
        ab[u - d, :d] = 0.0  # the unused corner of the band storage
    return ab.astype(dtype), rng.normal(size=n).astype(dtype)


def _dense(ab: np.ndarray) -> np.ndarray:
    u, n = ab.shape[0] - 1, ab.shape[1]
    a = np.zeros((n, n))
    for d in range(u + 1):
        i = np.arange(n - d)
        a[i, i + d] = a[i + d, i] = ab[u - d, d:]
    return a


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_same_as_scipy_bit_for_bit(dtype):
    """The wrapper loaded on its own gives what scipy.linalg.solveh_banded gives, bit for
    bit, and solves the system."""
    from scipy.linalg import solveh_banded

    assert banded.load_lapack() is not False  # this environment's scipy has the wrapper
    rng = np.random.default_rng(0)
    for n, u in ((50, 2), (350, 70), (700, 70)):
        ab, b = _system(rng, n, u, dtype)
        want = solveh_banded(ab.copy(), b, lower=False, check_finite=False, overwrite_ab=True)
        got = banded.solve_spd_banded(ab.copy(), b)
        assert got.dtype == dtype and np.array_equal(got, want)
        tol = 1e-4 if dtype == np.float32 else 1e-10
        np.testing.assert_allclose(_dense(ab) @ got, b, atol=tol * np.abs(b).max())


def test_not_positive_definite_is_a_solver_error():
    rng = np.random.default_rng(1)
    ab, b = _system(rng, 40, 3, np.float64)
    ab[3, 17] = -5.0
    with pytest.raises(SolverError, match="not positive definite") as err:
        banded.solve_spd_banded(ab, b)
    assert isinstance(err.value, VaicError)


def test_bad_arguments_are_refused():
    ab, b = _system(np.random.default_rng(2), 20, 3, np.float64)
    with pytest.raises(ValueError, match="one dtype"):
        banded.solve_spd_banded(ab, b.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(n,\)"):
        banded.solve_spd_banded(ab, b[:-1])


def test_falls_back_to_scipy_without_the_wrapper(monkeypatch):
    """Where scipy's wrapper cannot be loaded on its own, scipy.linalg solves, with the
    same result and the same error."""
    from scipy.linalg import solveh_banded

    monkeypatch.setattr(banded, "_FLAPACK", False)
    ab, b = _system(np.random.default_rng(3), 100, 6, np.float32)
    want = solveh_banded(ab.copy(), b, lower=False, check_finite=False)
    assert np.array_equal(banded.solve_spd_banded(ab.copy(), b), want)
    ab[6, 10] = -1.0
    with pytest.raises(SolverError):
        banded.solve_spd_banded(ab, b)


def test_does_not_import_scipy_linalg():
    """The point of the module: a process that solves never imports scipy.linalg."""
    code = (
        "import sys, numpy as np\n"
        "from hoidata.banded import solve_spd_banded\n"
        "ab = np.zeros((3, 10)); ab[2] = 2.0\n"
        "x = solve_spd_banded(ab, np.ones(10))\n"
        "assert np.allclose(x, 0.5)\n"
        "print('scipy.linalg' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_tests_run_the_solvers_blas_on_one_thread():
    """conftest limits every BLAS to one thread, as `vaic retarget` runs (the solver's
    single-precision solve rounds differently with more): that includes scipy's, which
    `hoidata.banded` loads on first use rather than at import."""
    from threadpoolctl import threadpool_info

    banded.load_lapack()
    blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert blas and all(i["num_threads"] == 1 for i in blas), blas
