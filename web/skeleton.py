"""The human skeleton's bones: parent links of SMPL / OMOMO joint names, else a minimum
spanning tree of the first frame's joints."""

from __future__ import annotations

import numpy as np

_SMPL_PARENTS = {
    "L_Hip": "Pelvis",
    "R_Hip": "Pelvis",
    "Torso": "Pelvis",
    "Spine1": "Pelvis",
    "L_Knee": "L_Hip",
    "R_Knee": "R_Hip",
    "Spine": "Torso",
    "Spine2": "Spine1",
    "L_Ankle": "L_Knee",
    "R_Ankle": "R_Knee",
    "Chest": "Spine",
    "Spine3": "Spine2",
    "L_Toe": "L_Ankle",
    "R_Toe": "R_Ankle",
    "L_Foot": "L_Ankle",
    "R_Foot": "R_Ankle",
    "Neck": "Chest",
    "L_Thorax": "Chest",
    "R_Thorax": "Chest",
    "L_Collar": "Spine3",
    "R_Collar": "Spine3",
    "Head": "Neck",
    "L_Shoulder": "L_Thorax",
    "R_Shoulder": "R_Thorax",
    "L_Elbow": "L_Shoulder",
    "R_Elbow": "R_Shoulder",
    "L_Wrist": "L_Elbow",
    "R_Wrist": "R_Elbow",
    "L_Hand": "L_Wrist",
    "R_Hand": "R_Wrist",
}


def skeleton_bones(names: tuple[str, ...], joints0: np.ndarray) -> np.ndarray:
    """(E, 2) joint index pairs to draw as bones.

    Known SMPL / OMOMO names use their parent table (fingers `<side>_<finger><k>` hang
    from the wrist); any other joint is joined to its nearest joint already in the tree
    (a minimum spanning tree of the first frame's positions).
    """
    index = {n: i for i, n in enumerate(names)}
    parent: dict[int, int] = {}
    for i, n in enumerate(names):
        p = _SMPL_PARENTS.get(n)
        if p is None and len(n) > 3 and n[:2] in ("L_", "R_") and n[-1].isdigit():
            k = int(n[-1])
            p = f"{n[:2]}Wrist" if k == 1 else f"{n[:-1]}{k - 1}"
            if p not in index and k == 1:
                p = f"{n[:2]}Hand" if f"{n[:2]}Hand" in index else None
        if p is not None and p in index:
            parent[i] = index[p]
    # Attach the rest (and disconnected parts) by a minimum spanning tree.
    n = len(names)
    if n <= 1:
        return np.zeros((0, 2), dtype=np.int64)
    adj: dict[int, set[int]] = {i: set() for i in range(n)}
    for c, p in parent.items():
        adj[c].add(p)
        adj[p].add(c)
    comp = -np.ones(n, dtype=np.int64)
    for s in range(n):
        if comp[s] >= 0:
            continue
        stack = [s]
        comp[s] = s
        while stack:
            u = stack.pop()
            for v in adj[u]:
                if comp[v] < 0:
                    comp[v] = s
                    stack.append(v)
    edges = [(c, p) for c, p in parent.items()]
    d = np.linalg.norm(joints0[:, None] - joints0[None], axis=-1)
    while len(set(comp.tolist())) > 1:
        root = comp[index.get("Pelvis", 0)]
        inside = comp == root
        sub = d[np.ix_(inside, ~inside)]
        a, b = np.unravel_index(np.argmin(sub), sub.shape)
        ia, ib = np.flatnonzero(inside)[a], np.flatnonzero(~inside)[b]
        edges.append((int(ib), int(ia)))
        comp[comp == comp[ib]] = root
    return np.asarray(edges, dtype=np.int64).reshape(-1, 2)
