"""Run `python -m vaic ...` as a user would, in a subprocess of the repository's code."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run_vaic(*args: str) -> subprocess.CompletedProcess:
    """`python -m vaic ARGS` from the repository root, output captured as text."""
    return subprocess.run(
        [sys.executable, "-m", "vaic", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        cwd=REPO,
    )
