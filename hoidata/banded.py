"""Symmetric positive definite banded solves (LAPACK's ?pbsv) without importing
scipy.linalg.

`import scipy.linalg` costs about 0.14 s per process on the development machine (its
package init loads scipy's array-API layer, which imports numpy.f2py, numpy.testing and
more): more than all the banded solves of a clip. ?pbsv is the one LAPACK routine the
batched solver needs, so `solve_spd_banded` loads scipy's compiled LAPACK wrapper
(`scipy/linalg/_flapack`, the one `scipy.linalg.solveh_banded` calls) by itself, from
scipy's installed package folder, and calls its ?pbsv as solveh_banded does: the same
routine, the same result, bit for bit (`tests/test_banded.py`). Where that wrapper cannot
be found or loaded (another scipy layout), `scipy.linalg.solveh_banded` is used.

The wrapper, and scipy's BLAS with it, is loaded on the first solve (`load_lapack`), not at
import: a threadpoolctl limit on BLAS threads set before then does not reach it (the
tests call `load_lapack` first; `vaic retarget` sets OPENBLAS_NUM_THREADS, which does).
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys

import numpy as np

from hoidata.errors import SolverError
from hoidata.user_cache import package_folder

_NAME = "scipy.linalg._flapack"
#: The loaded wrapper module, False where it could not be loaded, None before trying.
_FLAPACK = None


def load_lapack():
    """scipy's LAPACK wrapper module, loaded without its package (once per process; the
    first `solve_spd_banded` does it too); False where it cannot be (then scipy.linalg is
    imported instead). Its BLAS is loaded with it: a thread limit set by threadpoolctl
    before reaches it only if this ran first (OPENBLAS_NUM_THREADS in the environment
    always does). `vaic retarget` sets that variable before its first solve."""
    global _FLAPACK
    if _FLAPACK is None:
        _FLAPACK = sys.modules.get(_NAME) or _load_flapack() or False
    return _FLAPACK


def _load_flapack():
    scipy = package_folder("scipy")
    if scipy is None:
        return None
    folder = scipy / "linalg"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"_flapack{suffix}"
        if not path.is_file():
            continue
        try:
            loader = importlib.machinery.ExtensionFileLoader(_NAME, str(path))
            module_spec = importlib.util.spec_from_file_location(_NAME, path, loader=loader)
            module = importlib.util.module_from_spec(module_spec)
            loader.exec_module(module)
        except (ImportError, OSError):
            return None
        # not registered in sys.modules: scipy.linalg, when imported, loads its own
        return module if hasattr(module, "spbsv") and hasattr(module, "dpbsv") else None
    return None


def solve_spd_banded(ab: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b for a symmetric positive definite banded A given by its upper band
    ab (u + 1, n) (LAPACK's upper band storage, as `scipy.linalg.solveh_banded` with
    lower=False), float32 or float64, b (n,) of the same dtype. ab is overwritten (with
    its Cholesky factor). A SolverError where A is not positive definite."""
    flapack = load_lapack()
    if flapack is False:
        from scipy.linalg import LinAlgError, solveh_banded

        try:
            return solveh_banded(ab, b, lower=False, check_finite=False, overwrite_ab=True)
        except LinAlgError as exc:
            raise SolverError(f"banded solve: {exc}") from None
    if ab.dtype != b.dtype or ab.dtype not in (np.float32, np.float64) or ab.ndim != 2:
        raise ValueError(
            f"expected ab (u + 1, n) and b (n,) of one dtype, float32 or float64; got "
            f"{ab.dtype} {ab.shape} and {b.dtype} {b.shape}"
        )
    if ab.shape[0] < 3 or ab.shape[1] != b.shape[0]:
        # (solveh_banded takes a tridiagonal system, u = 1, to ?ptsv instead)
        raise ValueError(f"expected ab (u + 1 >= 3, n) and b (n,); got {ab.shape} and {b.shape}")
    pbsv = flapack.spbsv if ab.dtype == np.float32 else flapack.dpbsv
    _, x, info = pbsv(ab, b, lower=0, overwrite_ab=1, overwrite_b=0)
    if info > 0:
        raise SolverError(f"banded solve: {info}th leading minor not positive definite")
    if info < 0:
        raise ValueError(f"illegal value in argument {-info} of LAPACK ?pbsv")
    return x
