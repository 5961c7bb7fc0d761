"""The clip's sidecar files as the viewer uses them (contact labels, quality report)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hoidata.errors import VaicError


def read_contacts(path: Path) -> dict[str, Any]:
    """fps, body_names (n robot bodies) and body_object_contact (T, n) bool."""
    try:
        with np.load(path, allow_pickle=False) as z:
            contact = np.asarray(z["body_object_contact"]).astype(bool)
            names = tuple(str(x) for x in z["body_names"])
            fps = float(z["fps"]) if "fps" in z.files else float("nan")
    except Exception as exc:
        raise VaicError(f"{path}: unreadable contacts file: {type(exc).__name__}: {exc}") from None
    if contact.ndim != 2 or len(names) < contact.shape[1]:
        raise VaicError(f"{path}: body_object_contact {contact.shape} vs {len(names)} body names")
    return {"fps": fps, "body_names": names[: contact.shape[1]], "body_object_contact": contact}


def read_quality(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except Exception as exc:
        raise VaicError(f"{path}: unreadable quality report: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise VaicError(f"{path}: the quality report is not a JSON object")
    return data
