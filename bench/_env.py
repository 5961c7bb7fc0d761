"""The environment a benchmark script runs in, set up before numpy or the repo's packages
are imported: the repository root on sys.path (run as a script, sys.path[0] is bench/,
where bench/retarget.py or bench/sim.py would shadow the `retarget` or `sim` package),
MENAGERIE_ROOT defaulting
to ../shared/menagerie, and optionally one CPU core."""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
SHARED = REPO.parent / "shared"
DEFAULT_CLIP = SHARED / "data" / "omomo" / "sub3_largebox_003.pt"
#: The CPUs this process could run on before `setup` pinned it (for child processes that
#: are to use several cores).
CPUS_AT_START: set[int] | None = (
    set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
)


def setup(*, one_core: bool, one_blas_thread: bool = False) -> None:
    """`one_core`: pin the process to one CPU and BLAS to one thread; `one_blas_thread`:
    BLAS on one thread only (the process may still use several cores)."""
    if one_core or one_blas_thread:
        # The BLAS pools must be sized before numpy is imported.
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    if one_core:
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    menagerie = SHARED / "menagerie"
    if menagerie.is_dir():
        os.environ.setdefault("MENAGERIE_ROOT", str(menagerie))
    if sys.path and Path(sys.path[0] or ".").resolve() == HERE:
        sys.path[0] = str(REPO)
    elif str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
