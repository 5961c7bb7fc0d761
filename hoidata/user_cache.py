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


def user_cache_unsafe(path: Path) -> str:
    """Why a cached file must not be trusted (read as data or loaded as code): it or its
    folder belongs to another user, is writable by its group or by others (a shared
    cache folder), or cannot be checked. Empty where it is safe; on systems without
    file owners nothing is checked."""
    if not hasattr(os, "getuid"):
        return ""
    for item in (path, path.parent):
        try:
            st = item.stat()
        except OSError as exc:
            return f"{item} cannot be checked: {exc.strerror or exc}"
        if st.st_uid != os.getuid():
            return f"{item} belongs to another user (uid {st.st_uid})"
        if st.st_mode & 0o022:
            return f"{item} is writable by its group or by others (mode {st.st_mode & 0o777:o})"
    return ""
