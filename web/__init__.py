"""The web viewer: `vaic view PATH...` serves the motion files under PATH in a browser.

- `web.catalog`: the files the viewer may show (listing, clip grouping, ghost pairing,
  refusal of any path outside the roots); pure Python.
- `web.scene`: per-frame world poses of the robot's visual geoms (precomputed with numpy)
  and the drawing of the robot, the object, the human skeleton and the ghost in viser.
- `web.app`: `ViewerApp`, the viser server with its GUI (clip list, timeline, plots,
  quality table, downloads, HTML export).
- `web.export`: a self-contained HTML replay of a clip.

See docs/viewer.md.
"""
