"""The batched solver's banded Cholesky, compiled from C (`hoidata/_band.c`) once per
environment: about 2x faster than LAPACK's ?pbsv on the solver's systems.

The solver's normal equations have bandwidth u = 2 nv (70 for the G1) over T nv unknowns;
their single-precision Cholesky was about a third of a clip's solve. LAPACK's ?pbtrf
(OpenBLAS's is the reference code) runs at about 6.5 GFMA/s on the development machine;
`_band.c` stores the band by rows in blocks of 8 that share their columns, so that a
block's update of the next is a dense product, and runs at about 2x that
(docs/retargeting.md, "The banded Cholesky"; `bench/retarget.py`'s `VAIC_BANDED=lapack`
row times the whole process with LAPACK's). numba's loop vectorizer did not vectorize the
same loops (docs/retargeting.md, session 13).

- **Build**: with $CC, else the C compiler Python was built with (sysconfig's CC), else
  `cc`, `-O2 -march=native` (this machine's instruction set, as the numba kernels are
  compiled: `hoidata.aot`), into the kernels' cache folder (`hoidata.aot.cache_root`) through a temporary
  file renamed into place. The key hashes the C source, the compiler and its flags, and
  the CPU. About 0.3 s, once; a message on stderr says so.
- **Falling back**: where there is no compiler or the build fails (recorded beside the
  build as ``.failed``, not retried for that key), or ``VAIC_BANDED=lapack``, the solver
  uses LAPACK's ?pbsv (`hoidata.banded`) as before, with a warning saying why (once per
  process). The two round differently (single precision, another order of operations):
  a motion retargeted with one differs from the other's in the last digits, and the
  batched solver's slow directions can carry that further (docs/retargeting.md).
- **Only its own builds are loaded** (`hoidata.user_cache.user_cache_unsafe`): a
  shared library runs as code in the process.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import platform
import sys
import warnings
from pathlib import Path

import numpy as np

from hoidata.aot import cache_root, cpu_identity, env_choice
from hoidata.errors import SolverError
from hoidata.user_cache import prepare_folder, user_cache_unsafe

#: Environment variable: "c" (the default) builds and uses `_band.c`; "lapack" uses
#: LAPACK's ?pbsv (`hoidata.banded`).
MODE_ENV = "VAIC_BANDED"
MODES = ("c", "lapack")
SOURCE = Path(__file__).with_name("_band.c")
#: -O2: GCC 12 made the factorization about 10 % slower with -O3 (session 13).
FLAGS = ("-O2", "-march=native", "-std=gnu99", "-fPIC", "-shared")

_LIB = None  # the loaded library; False where none is used
_STATUS = "not loaded"
_WARNED: set[str] = set()


def mode() -> str:
    """$VAIC_BANDED ("c" by default); a ConfigError names the valid values."""
    return env_choice(MODE_ENV, MODES)


def compiler() -> list[str]:
    """The C compiler command: $CC, else sysconfig's CC (the one Python was built with),
    else cc."""
    import shlex

    cc = os.environ.get("CC")
    if not cc:
        import sysconfig

        cc = sysconfig.get_config_var("CC") or "cc"
    return shlex.split(cc)


def library_path() -> Path:
    """Where the compiled library lives (or will), by the key of its build."""
    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(repr((compiler(), FLAGS)).encode())
    h.update(platform.machine().encode() + sys.platform.encode() + cpu_identity())
    suffix = ".dll" if sys.platform == "win32" else ".so"
    return cache_root() / f"vaic_band_{h.hexdigest()[:24]}{suffix}"


def status() -> str:
    """How the banded solves run: 'compiled (path)', 'LAPACK (...why...)', or 'not
    loaded' before the first."""
    return _STATUS


def library():
    """The loaded library (built first where there is none), or False: use LAPACK."""
    global _LIB, _STATUS
    if _LIB is None:
        _LIB, _STATUS = _load()
        if _LIB is False and _STATUS not in _WARNED and mode() != "lapack":
            _WARNED.add(_STATUS)
            warnings.warn(
                f"vaic: the banded solves use LAPACK, not the compiled {SOURCE.name}: "
                f"{_STATUS} (set {MODE_ENV}=lapack to skip the attempt)",
                RuntimeWarning,
                stacklevel=3,
            )
    return _LIB


def _load():
    if mode() == "lapack":
        return False, f"LAPACK ({MODE_ENV}=lapack)"
    path = library_path()
    failed = path.with_name(path.name + ".failed")
    if not path.is_file():
        if failed.is_file():
            return False, f"LAPACK (the build failed before; why: {failed}; delete it to retry)"
        unwritable = prepare_folder(path.parent)
        if unwritable:
            return False, f"LAPACK (the cache cannot be written: {unwritable})"
        import subprocess

        try:
            _build(path)
        except (OSError, subprocess.SubprocessError) as exc:
            reason = f"{type(exc).__name__}: {exc}".strip()
            with contextlib.suppress(OSError):
                failed.write_text(reason + "\n")
            return False, (
                f"LAPACK (the build failed: {reason.splitlines()[0][:300]}; recorded in "
                f"{failed}; delete it to retry)"
            )
    unsafe = user_cache_unsafe(path)
    if unsafe:
        return False, f"LAPACK (not loading {path}: {unsafe})"
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        return False, f"LAPACK (could not load {path}: {exc})"
    ptr, long_ = ctypes.c_void_p, ctypes.c_long
    lib.vaic_band_rows.argtypes = [long_]
    lib.vaic_band_rows.restype = long_
    lib.vaic_band_width.argtypes = [long_]
    lib.vaic_band_width.restype = long_
    lib.vaic_band_step.argtypes = [ptr, long_, ptr, ptr, long_, long_, ctypes.c_double, ptr]
    lib.vaic_band_step.restype = long_
    lib.vaic_band_factor.argtypes = [ptr, long_, long_, long_]
    lib.vaic_band_factor.restype = long_
    lib.vaic_band_solve.argtypes = [ptr, long_, long_, long_, ptr]
    lib.vaic_band_solve.restype = None
    return lib, f"compiled ({path})"


def _build(path: Path) -> None:
    """Compile `_band.c` into `path` (a temporary file beside it, renamed into place)."""
    import shlex
    import subprocess
    import tempfile

    print(
        f"vaic: compiling the banded solver ({SOURCE.name}) once for this environment into "
        f"{path.parent}",
        file=sys.stderr,
        flush=True,
    )
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".build-", suffix=path.suffix)
    os.close(fd)
    try:
        cmd = [*compiler(), *FLAGS, "-o", tmp, str(SOURCE), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise OSError(
                f"{shlex.join(cmd)} exited with {done.returncode}: {done.stderr.strip()[-1500:]}"
            )
        os.chmod(tmp, 0o755)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


class BandRows:
    """The solver's system in `_band.c`'s storage, for T frames of nv unknowns: the
    matrix's rows (padded) and a right-hand side with room past its end, allocated once
    and reused by each `solve`."""

    def __init__(self, lib, t_count: int, nv: int):
        self.lib, self.t_count, self.nv = lib, t_count, nv
        self.n, self.u = t_count * nv, 2 * nv
        self.w = int(lib.vaic_band_width(self.u))
        self.rows = np.zeros((int(lib.vaic_band_rows(self.n)), self.w), dtype=np.float32)
        self.y = np.zeros(self.n + self.w, dtype=np.float32)

    def solve(self, hess: np.ndarray, diag: np.ndarray, accel_w: float, rhs: np.ndarray):
        """x (T nv,) float32 with (blockdiag(hess + diag) + accel_w kron(D^T D, I)) x = rhs:
        hess (T, nv, nv) upper triangles used, diag (T, nv) (both taken as C-contiguous
        float64), rhs (T nv,). A SolverError where the system is not positive definite."""
        t_count, nv = self.t_count, self.nv
        if hess.shape != (t_count, nv, nv) or diag.shape != (t_count, nv):
            raise ValueError(
                f"expected hess ({t_count}, {nv}, {nv}) and diag ({t_count}, {nv}); got "
                f"{hess.shape} and {diag.shape}"
            )
        hess = np.ascontiguousarray(hess, dtype=np.float64)
        diag = np.ascontiguousarray(diag, dtype=np.float64)
        y = self.y
        y[: self.n] = rhs
        y[self.n :] = 0.0
        bad = self.lib.vaic_band_step(
            self.rows.ctypes.data, self.w, hess.ctypes.data, diag.ctypes.data, t_count, nv,
            accel_w, y.ctypes.data,
        )  # fmt: skip
        if bad >= 0:
            raise SolverError(
                f"banded solve: the {bad + 1}th leading minor is not positive definite"
            )
        return y[: self.n].copy()
