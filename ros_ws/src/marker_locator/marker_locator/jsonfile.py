"""Reading the locator's JSON files: a user's file, or the one packaged with marker_locator
(ROS-free)."""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ModelError


def load_json(path: str | os.PathLike[str] | None, packaged: str, what: str
              ) -> tuple[Any, str]:
    """(the parsed JSON, where it came from) of `path`, or of the packaged
    `models/<packaged>` when `path` is None or "". `what` names the file in the errors
    ("model", "calibration"); every failure is a one-line ModelError naming the file."""
    if not path:
        where = f"packaged {what} {packaged}"
        try:
            text = resources.files("marker_locator").joinpath(
                "models", packaged).read_text(encoding="utf-8")
        except (OSError, FileNotFoundError):
            raise ModelError(f"{where}: not found in the marker_locator package") from None
    else:
        p = Path(path)
        where = str(p)
        if not p.is_file():
            raise ModelError(f"{p}: {what} file not found")
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"{p}: cannot read: {exc}") from None
    try:
        return json.loads(text), where
    except json.JSONDecodeError as exc:
        raise ModelError(f"{where}: not valid JSON (line {exc.lineno})") from None
