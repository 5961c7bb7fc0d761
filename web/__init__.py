"""The web viewer: `vaic view PATH...` serves motion files and evaluation runs in a browser.

- `web.catalog`: the files the viewer may show (listing, clip grouping, ghost pairing,
  refusal of any path outside the roots); `web.origin`: refusal of foreign origins.
- `web.geoms`, `web.skeleton`, `web.sidecars`, `web.track`: the robot's meshes, the
  skeleton's bones, the sidecar readers, a motion precomputed for display.
- `web.drawing`, `web.scene`, `web.overlay`: drawing in viser (robot meshes; the whole
  scene; s_obj_hat and a compared robot).
- `web.evaldata`, `web.episode`: evaluation runs (folders, the results database) and an
  episode's series.
- `web.plots`, `web.clip_plots`, `web.tables`, `web.eval_panel`: the panel's plots,
  tables and episode browser.
- `web.app` (+ `web.playback`, `web.track_cache`, `web.episodes`, `web.downloads`):
  `ViewerApp`, the server and its GUI; `web.export`: a self-contained HTML replay.

See docs/viewer.md.
"""
