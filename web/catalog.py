"""The viewer's catalog: which files it may show, grouped by clip.

The viewer is given roots (folders, files or glob patterns). A scan walks them and sorts
every file into:

- **motion files** (`hoidata.motion` format, checked cheaply: the zip opens, `format` is
  `vaic.robot_motion`, the required arrays are there), grouped by **clip stem**: the file
  name up to its first dot (`sub3_largebox_003.npz` and `sub3_largebox_003.pred.npz`
  are both clip `sub3_largebox_003`). The first file of a clip is its main track, the
  others are its **ghosts** (e.g. a prediction against the ground truth): files named
  exactly `<clip>.npz` come first, then by root order and path;
- **sidecars** of a clip, found by name: `<clip>.quality.json`, `<clip>.commands.npz`,
  `<clip>.contacts.npz` (beside the motion first, else anywhere under the roots);
- **errors**: a `.npz` that does not open (truncated, half-written, garbage), a motion
  file that lacks a field or fails to load, a symlink that points outside the roots. They
  are listed with their message, never raised;
- anything else is skipped (other `.npz` kinds, hidden files such as the temporary files
  of atomic writes).

Every path the viewer reads goes through `Catalog.check_path`, which resolves symlinks
and `..` and refuses (`OutsideRootsError`, a `VaicError` and a `ValueError`) any path
outside the roots: the server never reads an arbitrary file.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import threading
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from hoidata.errors import MotionError, VaicError
from hoidata.motion import MOTION_FORMAT, RobotMotion

#: Sidecar kinds and the suffix after the clip stem.
SIDECAR_SUFFIXES: dict[str, str] = {
    "quality": ".quality.json",
    "commands": ".commands.npz",
    "contacts": ".contacts.npz",
}
#: Arrays a motion file must hold (besides `format`).
REQUIRED_KEYS = ("fps", "qpos", "joint_names", "body_names", "body_pos_w", "body_quat_w")


class OutsideRootsError(VaicError, ValueError):
    """A path outside the viewer's roots was asked for; it is refused."""


def clip_stem(name: str) -> str:
    """The clip a file belongs to: its name up to the first dot."""
    return name.split(".", 1)[0]


def sidecar_kind(name: str) -> str | None:
    """'quality', 'commands' or 'contacts' for a sidecar file name, else None."""
    for kind, suffix in SIDECAR_SUFFIXES.items():
        if name.endswith(suffix) and len(name) > len(suffix):
            return kind
    return None


@dataclasses.dataclass(frozen=True)
class MotionFile:
    """One motion file of the catalog."""

    path: Path
    """Resolved path (symlinks followed), inside the roots."""
    label: str
    """Shown in the GUI: the root's name and the path below it."""
    clip: str
    """The clip stem."""
    size: int
    mtime_ns: int
    fps: float
    num_frames: int
    root_index: int
    """Which root it was found under (for ordering)."""


@dataclasses.dataclass(frozen=True)
class CatalogError:
    """A file the catalog could not use, with the reason."""

    path: Path
    label: str
    message: str

    def line(self) -> str:
        return f"{self.label}: {self.message}"


@dataclasses.dataclass(frozen=True)
class ClipEntry:
    """The motion files of one clip: the main track first, then its ghosts."""

    name: str
    tracks: tuple[MotionFile, ...]

    @property
    def primary(self) -> MotionFile:
        return self.tracks[0]

    @property
    def ghosts(self) -> tuple[MotionFile, ...]:
        return self.tracks[1:]

    def track(self, label_or_path: str | Path) -> MotionFile:
        """The track with this label or (resolved) path."""
        for t in self.tracks:
            if t.label == str(label_or_path) or str(t.path) == str(label_or_path):
                return t
        raise VaicError(f"clip '{self.name}' has no track '{label_or_path}'")


@dataclasses.dataclass(frozen=True)
class CatalogScan:
    """The result of one scan of the roots."""

    clips: dict[str, ClipEntry]
    """By clip name, sorted by name."""
    errors: tuple[CatalogError, ...]
    sidecars: dict[tuple[str, str], tuple[Path, ...]]
    """(clip, kind) -> files, in scan order."""
    skipped: tuple[Path, ...] = ()
    """Files that are neither motions, sidecars nor errors."""

    @property
    def clip_names(self) -> list[str]:
        return list(self.clips)

    def sidecar(self, track: MotionFile, kind: str) -> Path | None:
        """The `kind` sidecar of a track: the one beside it, else the first under the roots."""
        found = self.sidecars.get((track.clip, kind), ())
        for p in found:
            if p.parent == track.path.parent:
                return p
        return found[0] if found else None

    def own_sidecar(self, track: MotionFile, kind: str) -> Path | None:
        """The `kind` sidecar beside the track only (for ghosts: never the main's)."""
        for p in self.sidecars.get((track.clip, kind), ()):
            if p.parent == track.path.parent:
                return p
        return None


def _expand_roots(paths: Iterable[str | Path]) -> list[Path]:
    out: list[Path] = []
    for raw in paths:
        p = Path(raw).expanduser()
        if p.exists():
            out.append(p)
            continue
        matches = sorted(glob.glob(str(raw), recursive=True)) if glob.has_magic(str(raw)) else []
        if not matches:
            raise VaicError(f"{raw}: path not found (give motion files or folders of them)")
        out += [Path(m) for m in matches]
    return out


def _probe_motion(path: Path) -> tuple[str, float, int] | tuple[str, str] | None:
    """('motion', fps, frames), ('error', message), or None for another kind of npz."""
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as exc:  # zipfile.BadZipFile, OSError, EOFError, ValueError, ...
        return (
            "error",
            f"not a readable .npz file (truncated or corrupted?): {type(exc).__name__}: {exc}",
        )
    try:
        with z:
            files = set(z.files)
            if "format" not in files:
                return None
            try:
                fmt = str(z["format"])
            except Exception as exc:
                return ("error", f"field 'format' unreadable: {type(exc).__name__}: {exc}")
            if fmt != MOTION_FORMAT:
                return None
            for key in REQUIRED_KEYS:
                if key not in files:
                    return ("error", f"field '{key}': missing")
            try:
                fps = float(z["fps"])
                with z.zip.open("qpos.npy") as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _, _ = np.lib.format.read_array_header_1_0(fh)
                    else:
                        shape, _, _ = np.lib.format.read_array_header_2_0(fh)
            except Exception as exc:
                return ("error", f"unreadable header: {type(exc).__name__}: {exc}")
            if not np.isfinite(fps) or fps <= 0:
                return ("error", f"field 'fps': expected a positive frame rate, got {fps}")
            if len(shape) != 2 or shape[0] < 1:
                return ("error", f"field 'qpos': expected shape (T, 7 + n), got {shape}")
            return ("motion", fps, int(shape[0]))
    except Exception as exc:  # a member that fails to decompress, ...
        return ("error", f"corrupted .npz: {type(exc).__name__}: {exc}")


class Catalog:
    """The files under the viewer's roots. Thread-safe; `scan()` may be called any time."""

    def __init__(self, roots: Sequence[str | Path]):
        if not roots:
            raise VaicError("give at least one motion file or folder to view")
        expanded = _expand_roots(roots)
        self.roots: tuple[Path, ...] = tuple(p.resolve() for p in expanded)
        self._root_names = tuple(
            (p.name or str(p)) if p.is_dir() else (p.parent.name or str(p.parent))
            for p in self.roots
        )
        self._lock = threading.Lock()
        self._probe_cache: dict[Path, tuple[tuple[int, int], object]] = {}
        self._load_errors: dict[Path, tuple[tuple[int, int], str]] = {}
        self._last: CatalogScan | None = None

    # -- refusal -----------------------------------------------------------------------
    def is_allowed(self, path: str | Path) -> bool:
        try:
            self.check_path(path)
        except OutsideRootsError:
            return False
        return True

    def check_path(self, path: str | Path) -> Path:
        """The resolved path if it lies inside the roots; else OutsideRootsError.

        A folder root admits every file below it (after resolving symlinks and `..`); a
        file root admits the file and its sidecars in the same folder.
        """
        resolved = Path(os.path.realpath(Path(path).expanduser()))
        for root in self.roots:
            if root.is_dir():
                if resolved == root or resolved.is_relative_to(root):
                    return resolved
            elif resolved == root or (
                resolved.parent == root.parent
                and sidecar_kind(resolved.name) is not None
                and clip_stem(resolved.name) == clip_stem(root.name)
            ):
                return resolved
        raise OutsideRootsError(
            f"{path}: outside the viewer's roots ({', '.join(map(str, self.roots))}); refused"
        )

    def label(self, path: Path) -> str:
        """Root name / path below the root, for display."""
        for name, root in zip(self._root_names, self.roots, strict=True):
            base = root if root.is_dir() else root.parent
            if path.is_relative_to(base):
                return f"{name}/{path.relative_to(base).as_posix()}"
        return path.name

    # -- scanning ----------------------------------------------------------------------
    def _walk(self) -> Iterable[tuple[int, Path]]:
        """(root index, path as found) of every candidate file, roots in order."""
        seen: set[Path] = set()
        for i, root in enumerate(self.roots):
            if root.is_file():
                candidates = [root] + [
                    root.parent / f"{clip_stem(root.name)}{suffix}"
                    for suffix in SIDECAR_SUFFIXES.values()
                ]
                for p in candidates:
                    if p.is_file() and p not in seen:
                        seen.add(p)
                        yield i, p
                continue
            for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
                dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
                for fn in sorted(filenames):
                    if fn.startswith("."):
                        continue  # hidden: e.g. the temporary file of an atomic write
                    p = Path(dirpath) / fn
                    if p not in seen:
                        seen.add(p)
                        yield i, p

    def scan(self) -> CatalogScan:
        """Walk the roots again (cheap for unchanged files: probes are cached)."""
        motions: list[MotionFile] = []
        errors: list[CatalogError] = []
        skipped: list[Path] = []
        sidecars: dict[tuple[str, str], list[Path]] = {}
        with self._lock:
            for root_index, found in self._walk():
                label = self.label(found)
                try:
                    path = self.check_path(found)
                except OutsideRootsError:
                    errors.append(
                        CatalogError(found, label, "refused: a symlink to outside the roots")
                    )
                    continue
                if not path.is_file():
                    errors.append(CatalogError(found, label, "broken symlink"))
                    continue
                kind = sidecar_kind(found.name)
                if kind is not None:
                    sidecars.setdefault((clip_stem(found.name), kind), []).append(path)
                    continue
                if not found.name.endswith(".npz"):
                    continue
                try:
                    st = path.stat()
                except OSError as exc:
                    errors.append(CatalogError(found, label, f"unreadable: {exc}"))
                    continue
                key = (st.st_mtime_ns, st.st_size)
                cached = self._probe_cache.get(path)
                if cached is not None and cached[0] == key:
                    probe = cached[1]
                else:
                    probe = _probe_motion(path)
                    self._probe_cache[path] = (key, probe)
                load_error = self._load_errors.get(path)
                if load_error is not None and load_error[0] == key:
                    errors.append(CatalogError(found, label, load_error[1]))
                    continue
                if probe is None:
                    skipped.append(found)
                elif probe[0] == "error":
                    errors.append(CatalogError(found, label, str(probe[1])))
                else:
                    motions.append(
                        MotionFile(
                            path=path,
                            label=label,
                            clip=clip_stem(found.name),
                            size=st.st_size,
                            mtime_ns=st.st_mtime_ns,
                            fps=float(probe[1]),
                            num_frames=int(probe[2]),
                            root_index=root_index,
                        )
                    )
        groups: dict[str, list[MotionFile]] = {}
        for m in motions:
            groups.setdefault(m.clip, []).append(m)
        clips = {}
        for name in sorted(groups):
            tracks = sorted(
                groups[name],
                key=lambda m: (Path(m.label).name != f"{m.clip}.npz", m.root_index, m.label),
            )
            clips[name] = ClipEntry(name=name, tracks=tuple(tracks))
        scan = CatalogScan(
            clips=clips,
            errors=tuple(errors),
            sidecars={k: tuple(v) for k, v in sidecars.items()},
            skipped=tuple(skipped),
        )
        self._last = scan
        return scan

    @property
    def last_scan(self) -> CatalogScan:
        """The latest scan (scanning now if there was none)."""
        return self._last if self._last is not None else self.scan()

    # -- reading -----------------------------------------------------------------------
    def load_motion(self, path: str | Path) -> RobotMotion:
        """Load a motion file inside the roots. A MotionError is remembered, so the file
        shows as an error line in the next scans (until it changes)."""
        resolved = self.check_path(path)
        try:
            return RobotMotion.load(resolved)
        except MotionError as exc:
            try:
                st = resolved.stat()
                with self._lock:
                    message = f"field '{exc.field}': {exc.detail}" if exc.field else exc.detail
                    self._load_errors[resolved] = ((st.st_mtime_ns, st.st_size), message)
            except OSError:
                pass
            raise

    def read_bytes(self, path: str | Path) -> bytes:
        """The bytes of a file inside the roots (refused otherwise)."""
        return self.check_path(path).read_bytes()

    def clip_files(self, track: MotionFile, scan: CatalogScan | None = None) -> list[Path]:
        """The files of a track to download: the motion and its sidecars."""
        scan = scan or self.last_scan
        files = [track.path]
        for kind in SIDECAR_SUFFIXES:
            p = scan.sidecar(track, kind)
            if p is not None:
                files.append(p)
        return [self.check_path(p) for p in files]
