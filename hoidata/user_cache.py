"""The user's cache folder for vaic's derived files (compiled kernels, object hulls):
rebuilt from their sources whenever missing, keyed by content hashes, safe to delete."""

from __future__ import annotations

import os
from pathlib import Path

#: Environment variable: the cache folder (default: $XDG_CACHE_HOME/vaic or ~/.cache/vaic).
CACHE_ENV = "VAIC_CACHE_DIR"


def user_cache_dir(kind: str) -> Path:
    """The folder of one kind of cached file: $VAIC_CACHE_DIR/<kind>, else
    $XDG_CACHE_HOME/vaic/<kind>, else ~/.cache/vaic/<kind> (not created here)."""
    base = os.environ.get(CACHE_ENV)
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = str(Path(xdg) / "vaic") if xdg else str(Path.home() / ".cache" / "vaic")
    return Path(base) / kind
