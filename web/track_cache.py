"""Loading tracks for the viewer (a mixin of `ViewerApp`): a motion file and its sidecars
(read by web.sidecars and commands.stream) built into a `TrackData`, cached by the files'
versions (six at most), so a rescan reloads only what changed."""

from __future__ import annotations

from commands.stream import read_commands
from hoidata.errors import VaicError
from hoidata.robot import RobotSource
from web.catalog import CatalogScan, MotionFile
from web.geoms import robot_source_for, robot_visual_geoms
from web.sidecars import read_contacts, read_quality
from web.track import TrackData, build_track

TEST_MODE_MESH_CELL_M = 0.01
"""Robot mesh simplification cell in test mode (390k -> 37k triangles for the G1)."""


class TrackLoaderMixin:
    @property
    def simplify_mesh_m(self) -> float | None:
        if self.options.simplify_mesh_m is not None:
            return self.options.simplify_mesh_m or None
        return TEST_MODE_MESH_CELL_M if self.options.test_mode else None

    def _geoms_for(self, motion):
        source = RobotSource(xml=self.options.robot_xml) if self.options.robot_xml else None
        return robot_visual_geoms(source or robot_source_for(motion), self.simplify_mesh_m)

    @staticmethod
    def _track_key(mf: MotionFile, scan: CatalogScan, own_sidecars: bool) -> tuple:
        """What a loaded track depends on: the motion file and its sidecars' versions."""
        side = scan.own_sidecar if own_sidecars else scan.sidecar
        parts: list[object] = [mf.path, mf.mtime_ns, mf.size, own_sidecars]
        for kind in ("quality", "commands", "contacts"):
            p = side(mf, kind)
            try:
                st = p.stat() if p is not None else None
            except OSError:
                st = None
            parts.append((p, st.st_mtime_ns, st.st_size) if st is not None else None)
        return tuple(parts)

    def _load_track(self, mf: MotionFile, scan: CatalogScan, *, own_sidecars: bool) -> TrackData:
        key = self._track_key(mf, scan, own_sidecars)
        cached = self._track_cache.get(key)
        if cached is not None:
            self._track_cache.move_to_end(key)
            return cached
        motion = self.catalog.load_motion(mf.path)
        geoms = self._geoms_for(motion)
        side = scan.own_sidecar if own_sidecars else scan.sidecar
        notes: list[str] = []

        def read(kind, reader):
            p = side(mf, kind)
            if p is None:
                return None, ""
            try:
                return reader(self.catalog.check_path(p)), self.catalog.label(p)
            except VaicError as exc:
                notes.append(str(exc))
                return None, ""

        quality, _ = read("quality", read_quality)
        commands, _ = read("commands", read_commands)
        contacts, contacts_name = read("contacts", read_contacts)
        track = build_track(
            motion,
            geoms,
            label=mf.label,
            path=mf.path,
            contacts=contacts,
            contacts_name=contacts_name,
            commands=commands,
            quality=quality,
            notes=tuple(notes),
        )
        self._track_cache[key] = track
        while len(self._track_cache) > 6:
            self._track_cache.popitem(last=False)
        return track
