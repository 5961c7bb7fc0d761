"""The clip's sidecar files as the viewer uses them (contact labels, quality report)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hoidata.errors import VaicError


def read_contacts(path: Path) -> dict[str, Any]:
    """fps, body_names (n robot bodies) and body_object_contact (T, n) bool, read by the
    commands stage's reader of its contacts format (`commands.contacts.load_contacts`)."""
    from commands.contacts import load_contacts

    try:
        labels = load_contacts(path)
    except VaicError:
        raise
    except Exception as exc:  # a zip that does not open, a bad member
        raise VaicError(f"{path}: unreadable contacts file: {type(exc).__name__}: {exc}") from None
    contact = np.asarray(labels.body_object_contact, dtype=bool)
    names = tuple(labels.body_names)
    if contact.ndim != 2 or len(names) < contact.shape[1]:
        raise VaicError(f"{path}: body_object_contact {contact.shape} vs {len(names)} body names")
    return {
        "fps": labels.fps,
        "body_names": names[: contact.shape[1]],
        "body_object_contact": contact,
    }


def read_quality(path: Path) -> dict[str, Any]:
    """The quality report's fields. A whole report is checked by its own reader
    (`retarget.quality.QualityReport.from_dict`); a partial one (other tools, older
    versions) is shown as it is."""
    import dataclasses

    from retarget.quality import QualityReport

    try:
        data = json.loads(Path(path).read_text())
    except Exception as exc:
        raise VaicError(f"{path}: unreadable quality report: {type(exc).__name__}: {exc}") from None
    if not isinstance(data, dict):
        raise VaicError(f"{path}: the quality report is not a JSON object")
    fields = {f.name for f in dataclasses.fields(QualityReport)}
    if fields <= set(data):
        try:
            QualityReport.from_dict({k: data[k] for k in fields})
        except (TypeError, ValueError) as exc:
            raise VaicError(f"{path}: bad quality report: {exc}") from None
    return data
