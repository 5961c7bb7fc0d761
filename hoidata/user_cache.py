"""The user's cache folder for vaic's derived files (compiled kernels, object hulls):
rebuilt from their sources whenever missing, keyed by content hashes, safe to delete."""

from __future__ import annotations

import importlib.util
import os
import tempfile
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


def prepare_folder(folder: Path) -> str:
    """Create `folder` where missing and make it safe to trust (`user_cache_unsafe`): a
    folder of ours that its group or others may write (a umask of 002) loses those
    bits. Returns why it cannot hold cached files (it cannot be created or written), or
    "" where it can."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        st = folder.stat()
        if hasattr(os, "getuid") and st.st_uid == os.getuid() and st.st_mode & 0o022:
            folder.chmod(st.st_mode & 0o755)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"{folder}: {exc.strerror or exc}"
    return ""


def module_file(module: str) -> bytes:
    """The bytes of a module's source file, found without importing it (for the keys of
    cached files); empty where there is none."""
    spec = importlib.util.find_spec(module)
    origin = Path(spec.origin) if spec is not None and spec.origin else None
    return origin.read_bytes() if origin is not None and origin.is_file() else b""


def package_folder(package: str) -> Path | None:
    """An installed package's folder, found without importing it (a subpackage imports
    its parents); None where there is no such package."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def package_file(package: str, name: str) -> bytes:
    """The bytes of file `name` in an installed package's folder (its version file, say),
    without importing more than the package; empty where there is none."""
    folder = package_folder(package)
    path = None if folder is None else folder / name
    return path.read_bytes() if path is not None and path.is_file() else b""
