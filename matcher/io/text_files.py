"""Reading a small text file of numbers (a map, landmark pairs) with one-line errors for what is not one."""
from __future__ import annotations

from pathlib import Path
from typing import Callable


def read_text(path: Path, error: Callable[[Path, str], Exception], *, contents: str, encoding: str = "utf-8") -> str:
    """The text of ``path``; ``error(path, message)`` is raised for an empty file or binary data. ``contents`` says
    what the file should hold, in the messages (e.g. 'vertex indices')."""
    data = path.read_bytes()
    if not data.strip():
        raise error(path, f"empty file (no {contents})")
    if b"\x00" in data:
        raise error(path, f"binary data, not a text file of {contents}")
    try:
        return data.decode(encoding)
    except UnicodeDecodeError:
        raise error(path, f"binary data, not a text file of {contents}") from None
