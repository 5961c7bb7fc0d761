"""c_t: the effector-object contact phase, debounced.

The raw phase is 1 in frames where an effector of the object's kind touches the object
(`ContactLabels.effector_object_contact`): the hands for a box, a cart and mesh objects
(OMOMO's are carried), the feet for a skateboard (riding it is standing on its deck);
`effectors='hands' | 'feet' | 'any'` overrides the kind. For hands, `hands='either'`
(default) or `hands='both'` (both hands) decides; for feet either foot counts. It is then debounced so that no phase (run of equal values) is shorter
than `min_duration_s` (default 0.3 s), i.e. `ceil(min_duration_s * fps)` frames.

Debounce rule (deterministic): while some interior run (one with a neighbour on both
sides) is shorter than the minimum, take the shortest one (the earliest among equally
short ones) and flip its value, which merges it into its neighbours. Every flip removes
runs, so it ends; long runs are only ever extended. The first and the last run are cut
by the clip's ends, so their length says nothing about flicker: they are kept (a robot
that reaches the object 0.2 s into a clip approaches for those 0.2 s, c = 0, instead of
being told it is in contact from the first frame).
"""

from __future__ import annotations

import math

import numpy as np

from commands.contacts import ContactLabels
from hoidata.errors import ConfigError

#: Default minimum phase duration, seconds.
MIN_PHASE_S = 0.3
HANDS = ("either", "both")
EFFECTOR_SETS = ("auto", "hands", "feet", "any")
#: The effectors whose contact with an object of a kind is the interaction.
EFFECTORS_BY_KIND = {"box": "hands", "cart": "hands", "skateboard": "feet", "mesh": "hands"}
_PROCEDURAL_KINDS = ("box", "cart", "skateboard")


def object_kind(object_name: str | None) -> str:
    """The kind of an object by its name: a procedural kind when the name starts with it
    (`skateboard`, `cart_003`, as `vaic objects build` names them), else 'mesh'."""
    name = (object_name or "").lower()
    for kind in _PROCEDURAL_KINDS:
        if name.startswith(kind):
            return kind
    return "mesh"


def resolve_effectors(effectors: str, object_name: str | None) -> str:
    """'hands' | 'feet' | 'any' for a setting in `EFFECTOR_SETS` and the object's name."""
    if effectors not in EFFECTOR_SETS:
        raise ConfigError(
            f"effectors: expected one of {', '.join(EFFECTOR_SETS)}, got '{effectors}'"
        )
    return EFFECTORS_BY_KIND[object_kind(object_name)] if effectors == "auto" else effectors


def runs(mask: np.ndarray) -> list[tuple[int, int, int]]:
    """Runs of equal values of a 1-D array: (value, start, stop) with stop exclusive."""
    x = np.asarray(mask).astype(np.int64).ravel()
    if x.size == 0:
        return []
    edges = np.flatnonzero(np.diff(x)) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [x.size]])
    return [(int(x[a]), int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def debounce(mask: np.ndarray, min_frames: int) -> np.ndarray:
    """(T,) bool mask with no run shorter than `min_frames` (see the module doc)."""
    min_frames = int(min_frames)
    if min_frames < 1:
        raise ConfigError(f"min_frames: expected at least 1, got {min_frames}")
    out = np.asarray(mask).astype(bool).ravel().copy()
    while True:
        r = runs(out)
        if len(r) <= 2:  # no interior run
            return out
        lengths = [stop - start for _, start, stop in r[1:-1]]
        k = int(np.argmin(lengths))  # the first of the shortest interior runs
        if lengths[k] >= min_frames:
            return out
        _, start, stop = r[k + 1]
        out[start:stop] = ~out[start:stop]


def min_phase_frames(min_duration_s: float, fps: float) -> int:
    """The fewest frames of a phase of at least `min_duration_s` at `fps` (>= 1)."""
    min_duration_s = float(min_duration_s)
    if not np.isfinite(min_duration_s) or min_duration_s < 0:
        raise ConfigError(f"min_phase_s: expected a non-negative duration, got {min_duration_s}")
    # A run of n frames lasts n / fps; the epsilon keeps 0.3 s * 50 fps at 15, not 16.
    return max(1, math.ceil(min_duration_s * float(fps) - 1e-9))


def raw_contact(
    labels: ContactLabels, hands: str = "either", effectors: str = "auto"
) -> np.ndarray:
    """(T,) bool: the effectors of the object's kind touch the object (module doc)."""
    if hands not in HANDS:
        raise ConfigError(f"hands: expected one of {', '.join(HANDS)}, got '{hands}'")
    which = resolve_effectors(effectors, labels.object_name)
    e = labels.effector_object_contact
    h = e[:, :2].any(axis=1) if hands == "either" else e[:, :2].all(axis=1)
    f = e[:, 2:].any(axis=1)
    return {"hands": h, "feet": f, "any": h | f}[which]


def contact_phase(
    labels: ContactLabels,
    fps: float,
    min_duration_s: float = MIN_PHASE_S,
    *,
    hands: str = "either",
    effectors: str = "auto",
) -> np.ndarray:
    """(T,) uint8 c_t: the debounced effector-object contact phase (see the module doc)."""
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ConfigError(f"fps: expected a positive frame rate, got {fps}")
    if abs(fps - float(labels.fps)) > 1e-9 * fps:
        raise ConfigError(f"fps: the labels are at {labels.fps} fps, not {fps}")
    mask = raw_contact(labels, hands, effectors)
    return debounce(mask, min_phase_frames(min_duration_s, fps)).astype(np.uint8)
