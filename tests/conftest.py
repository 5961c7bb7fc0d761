"""Shared test setup: the real data in ../shared (read in place, never copied)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
OMOMO_DIR = SHARED / "data" / "omomo"
OMOMO_CLIP = OMOMO_DIR / "sub3_largebox_003.pt"
OMOMO_MESH = OMOMO_DIR / "largebox.obj"

os.environ.setdefault("MENAGERIE_ROOT", str(SHARED / "menagerie"))


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread():
    """Every test with one BLAS thread, as `vaic retarget` pins each worker
    (`retarget.batch`): the tests check the numbers a user gets (the batched solver's
    single-precision banded solve rounds differently with more threads), and unpinned
    OpenBLAS threads made a banded solve 50x slower on the busy shared machine."""
    from threadpoolctl import threadpool_limits

    from hoidata.banded import load_lapack

    # The solver's LAPACK (scipy's, `hoidata.banded`) is loaded on first use: loaded now,
    # so that the limit reaches its BLAS too (threadpoolctl limits the loaded ones).
    load_lapack()
    with threadpool_limits(limits=1, user_api="blas"):
        yield


@pytest.fixture(scope="session")
def omomo_clip():
    from hoidata.readers import load_clip

    return load_clip(OMOMO_CLIP)


@pytest.fixture(scope="session")
def omomo_retarget(omomo_clip):
    """The shared clip retargeted once per test session (a few seconds)."""
    from retarget.pipeline import retarget_clip

    return retarget_clip(omomo_clip)


@pytest.fixture(scope="session")
def omomo_report(omomo_clip, omomo_retarget):
    """The quality report of `omomo_retarget`, computed once per test session, with the
    human's hand-object distances and the keypoint errors."""
    from retarget.quality import compute_quality, human_hand_object_distance

    return compute_quality(
        omomo_retarget.scene,
        omomo_retarget.motion,
        human_hand_dist_m=human_hand_object_distance(omomo_clip),
        keypoint_error_m=omomo_retarget.keypoint_error_m,
    )
