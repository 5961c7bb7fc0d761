"""Atomic file writes: write to a temporary file beside the target, then rename.

A crash or a bad input never leaves a half-written output under the final name.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from hoidata.errors import OutputError


def _default_mode() -> int:
    """0o666 less the process umask: what open() would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def ensure_writable_dir(folder: str | Path) -> Path:
    """Create `folder` (and its parents) if needed; OutputError, naming it, where it
    cannot be created or is not a writable folder."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError("the output folder is a file", path=folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"cannot create the output folder: {exc.strerror or exc}", path=folder
        ) from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError("the output folder is not writable", path=folder)
    return folder


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it to `target` on success.

    `suffix` keeps an extension on the temporary name for writers that insist on one
    (np.savez appends '.npz' otherwise).
    """
    target = Path(target)
    ensure_writable_dir(target.parent)
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=f".tmp{suffix}", dir=target.parent
        )
    except OSError as exc:
        raise OutputError(f"cannot write here: {exc.strerror or exc}", path=target) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _default_mode())  # mkstemp creates 0600; outputs are shared files
        try:
            os.replace(tmp_path, target)
        except OSError as exc:  # e.g. a folder of that name is in the way
            raise OutputError(f"cannot write here: {exc.strerror or exc}", path=target) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_open(target: str | Path, mode: str = "w", **kwargs) -> Iterator[IO]:
    """Open a temporary file for writing; it replaces `target` when the block succeeds."""
    with atomic_path(target) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh
