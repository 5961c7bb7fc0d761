"""Object point-cloud templates and their transform into the robot's frame.

The VAIC policy sees each object as a canonical point-cloud template P: `N` points on
the object's surface, in the object's own (mesh) frame, metres. The Privilege Adapter
poses P with the estimated object pose and expresses it in the robot's root frame:
s_geo = T(s_obj, P).

- `sample_template`: area-weighted uniform surface samples, then farthest-point
  sampling (FPS) down to `num_points`; deterministic for a seed.
- `save_template` / `load_template`: `.npy` files, written atomically.
- `heading_frame`, `template_in_frame`, `template_in_root_frame`: the transform in
  numpy (float64); the `*_torch` twins do the same on torch tensors of any float
  dtype and device, batched and differentiable. torch is imported only inside them.

Frames (z up, quaternions wxyz, see docs/conventions.md and docs/templates.md):

    p_f = R_f^T (R_o p + t_o - t_f)

with (t_o, R_o) the object pose in the world and (t_f, R_f) the frame's pose in the
world: the robot's pelvis (root) frame or its heading frame (yaw only, origin at the
root position, z kept).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoidata.atomic import atomic_path
from hoidata.errors import ConfigError, InputError, MeshError
from hoidata.rotations import (
    quat_apply,
    quat_conj,
    quat_from_yaw,
    quat_mul,
    quat_to_mat,
    yaw_of_quat,
)

if TYPE_CHECKING:  # pragma: no cover - typing only; torch is imported lazily
    import torch

#: Frames `template_in_root_frame` can express the template in.
ROOT_FRAMES = ("heading", "pelvis")

#: Quaternions shorter than this are rejected (no rotation can be read from them).
_MIN_QUAT_NORM = 1e-9


class PoseError(InputError, ValueError):
    """A pose array (position or quaternion) has the wrong shape or unusable values."""


# ---------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------


def _check_int(value: Any, field: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise MeshError(f"expected an integer >= {minimum}, got {value!r}", field=field)
    if value < minimum:
        raise MeshError(f"expected an integer >= {minimum}, got {value}", field=field)
    return int(value)


def _check_mesh(vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) after shape, type and range checks."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError):
        raise MeshError("expected a numeric (V, 3) array", field="vertices") from None
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise MeshError(f"expected shape (V, 3) with V >= 3, got {v.shape}", field="vertices")
    if not np.isfinite(v).all():
        raise MeshError("vertices hold NaN or inf", field="vertices")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
        raise MeshError(f"expected shape (F, 3) with F >= 1, got {f.shape}", field="faces")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.issubdtype(f.dtype, np.floating) or not np.array_equal(f, np.round(f)):
            raise MeshError(f"expected integer vertex indices, got dtype {f.dtype}", field="faces")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(
            f"vertex indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]",
            field="faces",
        )
    return v, f


def _face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    tris = v[f]
    return 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=-1)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int, seed: int | np.random.Generator = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Uniform random points on a triangle mesh's surface (area weighted).

    Returns (points (count, 3) float64, face index of each point (count,) int64). A
    face is drawn with probability proportional to its area (zero-area faces never),
    then a point uniformly inside it (folded barycentric coordinates, so the point is
    an exact convex combination of the face's corners). `seed` is an int or a numpy
    Generator; an int gives the same points every call."""
    v, f = _check_mesh(vertices, faces)
    count = _check_int(count, "count", 1)
    areas = _face_areas(v, f)
    total = float(areas.sum())
    if not np.isfinite(total) or total <= 1e-300:
        raise MeshError("the mesh has zero surface area (all faces degenerate)", field="faces")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    cdf = np.cumsum(areas)
    # side='right' skips zero-area faces: their cdf equals the previous face's.
    face_idx = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    face_idx = np.minimum(face_idx, len(f) - 1)
    uv = rng.random((count, 2))
    fold = uv.sum(axis=1) > 1.0
    uv[fold] = 1.0 - uv[fold]
    tris = v[f[face_idx]]
    points = (
        tris[:, 0] + uv[:, :1] * (tris[:, 1] - tris[:, 0]) + uv[:, 1:] * (tris[:, 2] - tris[:, 0])
    )
    return points, face_idx


def farthest_point_sampling(points: np.ndarray, k: int, start: int | None = None) -> np.ndarray:
    """Indices (k,) of a greedy farthest-point subset of points (M, 3).

    The first index is `start`, or by default the point farthest from the points'
    centroid (ties: the lowest index); each next one is the point farthest from those
    already chosen. Deterministic; O(k * M) time, O(M) memory."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise MeshError(f"expected shape (M, 3) with M >= 1, got {p.shape}", field="points")
    k = _check_int(k, "k", 1)
    if k > len(p):
        raise MeshError(f"cannot choose {k} points out of {len(p)}", field="k")
    if start is None:
        start = int(np.argmax(np.sum((p - p.mean(axis=0)) ** 2, axis=1)))
    elif not 0 <= start < len(p):
        raise MeshError(f"start index {start} is outside [0, {len(p) - 1}]", field="start")
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = start
    min_d2 = np.sum((p - p[start]) ** 2, axis=1)
    for i in range(1, k):
        nxt = int(np.argmax(min_d2))
        chosen[i] = nxt
        np.minimum(min_d2, np.sum((p - p[nxt]) ** 2, axis=1), out=min_d2)
    return chosen


def sample_template(
    vertices: np.ndarray,
    faces: np.ndarray,
    num_points: int = 256,
    seed: int = 0,
    oversample: int = 32,
) -> np.ndarray:
    """The object's canonical point-cloud template P (num_points, 3) float64.

    `num_points * oversample` uniform surface samples (`sample_surface`, numpy
    Generator seeded with `seed`) are thinned by farthest-point sampling, starting from
    the candidate farthest from the candidates' centroid. Points are in the mesh's
    frame and unit and in FPS order, so every prefix P[:n] is itself an even spread.
    The same inputs always give the same template."""
    num_points = _check_int(num_points, "num_points", 1)
    oversample = _check_int(oversample, "oversample", 1)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise MeshError(f"expected a non-negative integer seed, got {seed!r}", field="seed")
    candidates, _ = sample_surface(vertices, faces, num_points * oversample, seed=int(seed))
    return candidates[farthest_point_sampling(candidates, num_points)]


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------


def _check_template(
    points: Any, *, path: str | Path | None = None, field: str = "template"
) -> np.ndarray:
    try:
        p = np.asarray(points)
    except (TypeError, ValueError):
        raise MeshError("expected a numeric (N, 3) array", path=path, field=field) from None
    if p.dtype == object or not (
        np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)
    ):
        raise MeshError(
            f"expected a numeric (N, 3) array, got dtype {p.dtype}", path=path, field=field
        )
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise MeshError(f"expected shape (N, 3) with N >= 1, got {p.shape}", path=path, field=field)
    p = p.astype(np.float64)
    if not np.isfinite(p).all():
        raise MeshError("template points hold NaN or inf", path=path, field=field)
    return p


def save_template(path: str | Path, points: np.ndarray) -> Path:
    """Write a template (N, 3) as float64 `.npy` atomically; returns the path."""
    p = _check_template(points, path=path, field="points")
    path = Path(path)
    with atomic_path(path, suffix=".npy") as tmp:
        np.save(tmp, p, allow_pickle=False)
    return path


def load_template(path: str | Path) -> np.ndarray:
    """Read a template written by `save_template`: (N, 3) float64.

    Only plain numeric `.npy` arrays are accepted (no pickles); a wrong shape, dtype or
    a non-finite value raises MeshError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise MeshError("template file not found", path=path)
    try:
        data = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise MeshError(
            f"not a plain numeric .npy array ({exc}); pickled arrays are refused", path=path
        ) from None
    except (OSError, EOFError) as exc:
        raise MeshError(
            f"could not read a .npy array ({type(exc).__name__}: {exc})", path=path
        ) from None
    if not isinstance(data, np.ndarray):
        data.close()  # an .npz archive
        raise MeshError("expected a single .npy array, got an .npz archive", path=path)
    return _check_template(data, path=path, field="points")


# ---------------------------------------------------------------------------
# Transform, numpy
# ---------------------------------------------------------------------------


def _check_vec(a: Any, width: int, field: str) -> np.ndarray:
    try:
        x = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise PoseError(f"expected a numeric (..., {width}) array", field=field) from None
    if x.ndim < 1 or x.shape[-1] != width:
        raise PoseError(f"expected shape (..., {width}), got {x.shape}", field=field)
    if not np.isfinite(x).all():
        raise PoseError("holds NaN or inf", field=field)
    return x


def _check_quat(a: Any, field: str) -> np.ndarray:
    q = _check_vec(a, 4, field)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if (norm < _MIN_QUAT_NORM).any():
        raise PoseError("holds a zero quaternion (wxyz expected)", field=field)
    return q / norm


def _batch_shape(shapes: dict[str, tuple[int, ...]]) -> tuple[int, ...]:
    try:
        return tuple(np.broadcast_shapes(*shapes.values()))
    except ValueError:
        listed = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise PoseError(f"batch shapes do not match: {listed}") from None


def heading_frame(
    root_pos_w: np.ndarray, root_quat_wxyz: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The heading (yaw-only) frame at the robot's root: (pos_w (..., 3), quat_wxyz (..., 4)).

    Its origin is the root position itself (z kept, not dropped to the floor); its x
    axis is the root's x axis projected onto the floor plane, its z axis is world z.
    The quaternion is a pure z rotation by `yaw_of_quat(root_quat_wxyz)`. If the root's
    x axis points straight up or down the yaw is undefined and 0 is used."""
    pos = _check_vec(root_pos_w, 3, "root_pos_w").copy()
    quat = _check_quat(root_quat_wxyz, "root_quat_wxyz")
    _batch_shape({"root_pos_w": pos.shape[:-1], "root_quat_wxyz": quat.shape[:-1]})
    return pos, quat_from_yaw(yaw_of_quat(quat))


def template_in_frame(
    frame_pos_w: np.ndarray,
    frame_quat_wxyz: np.ndarray,
    obj_pos_w: np.ndarray,
    obj_quat_wxyz: np.ndarray,
    template: np.ndarray,
) -> np.ndarray:
    """Template points posed at the object pose, in a frame: (B, N, 3) float64.

    p_f = R_f^T (R_o p + t_o - t_f), for frame pose (t_f, R_f) and object pose
    (t_o, R_o), both in the world. Poses are (B, 3) / (B, 4) wxyz (any leading batch
    shape, broadcast together, also none); `template` is one shared (N, 3) or one per
    batch item (B, N, 3). Quaternions need not be unit; they are normalized."""
    fp = _check_vec(frame_pos_w, 3, "frame_pos_w")
    fq = _check_quat(frame_quat_wxyz, "frame_quat_wxyz")
    op = _check_vec(obj_pos_w, 3, "obj_pos_w")
    oq = _check_quat(obj_quat_wxyz, "obj_quat_wxyz")
    pts = np.asarray(template, dtype=np.float64)
    if pts.ndim < 2 or pts.shape[-1] != 3 or pts.shape[-2] < 1:
        raise MeshError(f"expected shape (N, 3) or (B, N, 3), got {pts.shape}", field="template")
    if not np.isfinite(pts).all():
        raise MeshError("template points hold NaN or inf", field="template")
    _batch_shape(
        {
            "frame_pos_w": fp.shape[:-1],
            "frame_quat_wxyz": fq.shape[:-1],
            "obj_pos_w": op.shape[:-1],
            "obj_quat_wxyz": oq.shape[:-1],
            "template": pts.shape[:-2],
        }
    )
    inv_f = quat_conj(fq)
    rot_rel = quat_to_mat(quat_mul(inv_f, oq))  # R_f^T R_o, (..., 3, 3)
    t_rel = quat_apply(inv_f, op - fp)  # R_f^T (t_o - t_f), (..., 3)
    return np.einsum("...ij,...nj->...ni", rot_rel, pts) + t_rel[..., None, :]


def _root_frame(frame: str) -> str:
    if frame not in ROOT_FRAMES:
        raise ConfigError(f"unknown frame {frame!r}; expected one of {', '.join(ROOT_FRAMES)}")
    return frame


def template_in_root_frame(
    root_pos_w: np.ndarray,
    root_quat_wxyz: np.ndarray,
    obj_pos_w: np.ndarray,
    obj_quat_wxyz: np.ndarray,
    template: np.ndarray,
    frame: str = "heading",
) -> np.ndarray:
    """s_geo: the posed template in the robot's root frame, (B, N, 3) float64.

    frame='heading': the yaw-only frame at the root (`heading_frame`); invariant to
    moving robot and object together by any yaw and translation, blind to the root's
    roll and pitch. frame='pelvis': the full root (pelvis) frame; invariant to any
    common rigid motion."""
    if _root_frame(frame) == "heading":
        fp, fq = heading_frame(root_pos_w, root_quat_wxyz)
    else:
        fp, fq = root_pos_w, root_quat_wxyz
    return template_in_frame(fp, fq, obj_pos_w, obj_quat_wxyz, template)


# ---------------------------------------------------------------------------
# Transform, torch (imported lazily)
# ---------------------------------------------------------------------------


def _as_tensors(named: dict[str, Any]) -> dict[str, torch.Tensor]:
    """All inputs as tensors of one floating dtype on one device.

    The dtype is the promotion of the tensors' dtypes (the default float dtype if none
    is floating); the device is the tensors' common device. Non-tensor inputs (numpy
    arrays, lists) are converted to that dtype and device."""
    import torch

    tensors = {k: v for k, v in named.items() if isinstance(v, torch.Tensor)}
    devices = {t.device for t in tensors.values()}
    if len(devices) > 1:
        listed = ", ".join(f"{k} on {t.device}" for k, t in tensors.items())
        raise PoseError(f"tensors are on different devices: {listed}")
    device = devices.pop() if devices else torch.device("cpu")
    dtype = None
    for t in tensors.values():
        dtype = t.dtype if dtype is None else torch.promote_types(dtype, t.dtype)
    if not tensors:
        arrays = [np.asarray(v) for v in named.values()]
        dtype = torch.float64 if any(a.dtype == np.float64 for a in arrays) else None
    if dtype is None or not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    out = {}
    for k, v in named.items():
        out[k] = torch.as_tensor(np.asarray(v) if not isinstance(v, torch.Tensor) else v).to(
            device=device, dtype=dtype
        )
    return out


def _check_shape_t(t: torch.Tensor, width: int, field: str) -> None:
    if t.ndim < 1 or t.shape[-1] != width:
        raise PoseError(f"expected shape (..., {width}), got {tuple(t.shape)}", field=field)


def heading_frame_torch(
    root_pos_w: torch.Tensor, root_quat_wxyz: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """`heading_frame` on torch tensors (any float dtype, device, batch shape).

    Differentiable except where the root's x axis points straight up or down (the
    yaw, atan2(0, 0), is then 0 and its gradient undefined)."""
    t = _as_tensors({"root_pos_w": root_pos_w, "root_quat_wxyz": root_quat_wxyz})
    _check_shape_t(t["root_pos_w"], 3, "root_pos_w")
    _check_shape_t(t["root_quat_wxyz"], 4, "root_quat_wxyz")
    _batch_shape(
        {"root_pos_w": t["root_pos_w"].shape[:-1], "root_quat_wxyz": t["root_quat_wxyz"].shape[:-1]}
    )
    from hoidata import rotations_torch as rt

    return t["root_pos_w"], rt.yaw_quat(rt.quat_normalize(t["root_quat_wxyz"]))


def template_in_frame_torch(
    frame_pos_w: torch.Tensor,
    frame_quat_wxyz: torch.Tensor,
    obj_pos_w: torch.Tensor,
    obj_quat_wxyz: torch.Tensor,
    template: torch.Tensor | np.ndarray,
) -> torch.Tensor:
    """`template_in_frame` on torch tensors: (B, N, 3) in the inputs' dtype and device.

    Differentiable in every input. `template` may be a numpy array (it is converted
    to the poses' dtype and device). Shapes are checked; values are not (that would
    synchronize with the device), so a zero quaternion gives NaN."""
    t = _as_tensors(
        {
            "frame_pos_w": frame_pos_w,
            "frame_quat_wxyz": frame_quat_wxyz,
            "obj_pos_w": obj_pos_w,
            "obj_quat_wxyz": obj_quat_wxyz,
            "template": template,
        }
    )
    _check_shape_t(t["frame_pos_w"], 3, "frame_pos_w")
    _check_shape_t(t["frame_quat_wxyz"], 4, "frame_quat_wxyz")
    _check_shape_t(t["obj_pos_w"], 3, "obj_pos_w")
    _check_shape_t(t["obj_quat_wxyz"], 4, "obj_quat_wxyz")
    pts = t["template"]
    if pts.ndim < 2 or pts.shape[-1] != 3 or pts.shape[-2] < 1:
        raise MeshError(
            f"expected shape (N, 3) or (B, N, 3), got {tuple(pts.shape)}", field="template"
        )
    _batch_shape(
        {
            "frame_pos_w": tuple(t["frame_pos_w"].shape[:-1]),
            "frame_quat_wxyz": tuple(t["frame_quat_wxyz"].shape[:-1]),
            "obj_pos_w": tuple(t["obj_pos_w"].shape[:-1]),
            "obj_quat_wxyz": tuple(t["obj_quat_wxyz"].shape[:-1]),
            "template": tuple(pts.shape[:-2]),
        }
    )
    import torch

    from hoidata import rotations_torch as rt

    inv_f = rt.quat_conj(rt.quat_normalize(t["frame_quat_wxyz"]))
    rot_rel = rt.quat_to_matrix(rt.quat_mul(inv_f, rt.quat_normalize(t["obj_quat_wxyz"])))
    t_rel = rt.quat_apply(inv_f, t["obj_pos_w"] - t["frame_pos_w"])
    return torch.einsum("...ij,...nj->...ni", rot_rel, pts) + t_rel[..., None, :]


def template_in_root_frame_torch(
    root_pos_w: torch.Tensor,
    root_quat_wxyz: torch.Tensor,
    obj_pos_w: torch.Tensor,
    obj_quat_wxyz: torch.Tensor,
    template: torch.Tensor | np.ndarray,
    frame: str = "heading",
) -> torch.Tensor:
    """`template_in_root_frame` on torch tensors (batched, differentiable)."""
    if _root_frame(frame) == "heading":
        fp, fq = heading_frame_torch(root_pos_w, root_quat_wxyz)
    else:
        fp, fq = root_pos_w, root_quat_wxyz
    return template_in_frame_torch(fp, fq, obj_pos_w, obj_quat_wxyz, template)


def rot6d_to_matrix_torch(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices from the 6D representation (..., 6).

    The inverse of `hoidata.rotations_torch.quat_to_rot6d` ([R[:, 0], R[:, 1]], Zhou et al.
    2019) for any input, also a network's unnormalized prediction: Gram-Schmidt makes the
    two columns orthonormal and the third is their cross product. Differentiable; a
    degenerate input (zero or parallel columns) gives a finite but meaningless rotation."""
    import torch

    _check_shape_t(rot6d, 6, "rot6d")
    a, b = rot6d[..., :3], rot6d[..., 3:]
    x = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True).clamp(min=1e-8)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True).clamp(min=1e-8)
    z = torch.linalg.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def template_from_object_state_torch(
    obj_pos_f: torch.Tensor, obj_rot6d_f: torch.Tensor, template: torch.Tensor
) -> torch.Tensor:
    """s_geo = T(s_obj, P) for an object state already expressed in a frame f.

    The same transform as `template_in_frame_torch` (p_f = R p + t with (t, R) the
    object's pose in f), for the pose as the policy's object state carries it: position
    (..., 3) and 6D orientation (..., 6) in f (the Object Adapter's prediction s_obj_hat
    or the task's clean s_obj). `template` (N, 3) or (..., N, 3), object frame. Returns
    (..., N, 3) in f; differentiable in every input (the student trains through it)."""

    _check_shape_t(obj_pos_f, 3, "obj_pos_f")
    if template.ndim < 2 or template.shape[-1] != 3:
        raise MeshError(
            f"expected shape (N, 3) or (B, N, 3), got {tuple(template.shape)}", field="template"
        )
    return template_from_pose_torch(obj_pos_f, rot6d_to_matrix_torch(obj_rot6d_f), template)


def template_from_pose_torch(
    obj_pos_f: torch.Tensor, obj_rot_f: torch.Tensor, template: torch.Tensor
) -> torch.Tensor:
    """T(s_obj, P) = R P + t for the object's pose in a frame f as position (..., 3) and
    rotation matrix (..., 3, 3): the one transform behind `template_from_object_state_torch`
    (the student's s_obj_hat) and the teacher's `object_points` observation (the task's
    clean s_obj). `template` (N, 3) or (..., N, 3), object frame; returns (..., N, 3)."""
    from hoidata.rotations_torch import small_matmul

    return small_matmul(template, obj_rot_f.transpose(-1, -2)) + obj_pos_f[..., None, :]
