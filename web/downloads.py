"""The viewer's files (a mixin of `ViewerApp`): the current track's motion and sidecars as
a zip sent to the browser, and the standalone HTML replay (web.export) written in the
background and sent too."""

from __future__ import annotations

import dataclasses
import io
import threading
import zipfile
from pathlib import Path

from hoidata.errors import VaicError
from web.export import export_html
from web.tables import md_escape


class FilesMixin:
    # -- files -------------------------------------------------------------------------
    def clip_archive(self) -> tuple[str, bytes]:
        """(file name, bytes) of a zip of the current track's files (motion + sidecars)."""
        with self._lock:
            if self.main is None:
                raise VaicError("no clip selected")
            files = self.catalog.clip_files(self._main_file(), self.scan)
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
                for p in files:
                    zf.writestr(p.name, self.catalog.read_bytes(p))
            return f"{self.entry.name}.zip", buf.getvalue()

    def download(self, client=None) -> str:
        """Send the current clip's files (a zip) to `client` (default: every client)."""
        name, content = self.clip_archive()
        target = client if client is not None else self.server
        target.send_file_download(name, content)
        self.gui_files.content = f"Sent `{name}` ({len(content) / 1e6:.1f} MB)."
        return name

    def export_html(self, path: str | Path | None = None) -> Path:
        """Write a standalone HTML replay of the current clip (and ghost); returns its path."""
        with self._lock:
            if self.main is None:
                raise VaicError("no clip selected")
            main, ghost = self.main, self.ghost
            options = dataclasses.replace(self.view.options) if self.view is not None else None
            if options is not None and not options.show_ghost:
                ghost = None
            name = self.entry.name
        target = Path(path) if path is not None else self.options.export_dir / f"{name}.html"
        out = export_html(
            main,
            main.geoms,
            target,
            ghost=ghost,
            options=options,
            shadows=self.shadows,
            fps_cap=self.options.export_fps,
            max_frames=self.options.export_max_frames,
        )
        self.last_export = out
        return out

    def _export_in_background(self, client) -> None:
        self.gui_files.content = "Exporting the HTML replay..."
        self.gui_export.disabled = True

        def work() -> None:
            try:
                out = self.export_html()
                size = out.stat().st_size
                msg = f"Wrote `{out}` ({size / 1e6:.1f} MB)."
                if client is not None:
                    client.send_file_download(out.name, out.read_bytes())
                self.gui_files.content = msg
            except Exception as exc:
                self.gui_files.content = (
                    f"⚠ export failed: {md_escape(f'{type(exc).__name__}: {exc}')}"
                )
            finally:
                self.gui_export.disabled = False

        threading.Thread(target=work, name="vaic-view-export", daemon=True).start()
