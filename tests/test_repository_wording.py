"""The repository describes the product as it is: no wording about development sessions in tracked text files.

Dates (2026-12-22) and versions (0.2.0) say when something changed; git history keeps the rest. pytest's
``scope="session"`` fixtures are the one legitimate use of the word and are allowed on their own lines.
"""
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEXT_SUFFIXES = {".py", ".md", ".toml", ".json", ".txt", ".cfg"}
EXTRA_FILES = {".ci/run"}
WORD = re.compile(r"\bsessions?\b", re.IGNORECASE)
ALLOWED_LINE = re.compile(r"""scope\s*=\s*["']session["']""")
THIS_FILE = Path(__file__).resolve().relative_to(ROOT).as_posix()


def session_wording(text: str) -> list[tuple[int, str]]:
    """(line number, line) of every line that speaks of sessions, except pytest's ``scope="session"`` lines."""
    return [(number, line.strip()) for number, line in enumerate(text.splitlines(), start=1)
            if WORD.search(line) and not ALLOWED_LINE.search(line)]


def tracked_text_files() -> list[str]:
    try:
        listing = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout (git ls-files failed)")
    paths = [name for name in listing.decode("utf-8", "replace").split("\0") if name]
    return [path for path in paths
            if path != THIS_FILE and (Path(path).suffix in TEXT_SUFFIXES or path in EXTRA_FILES)]


@pytest.mark.parametrize("text, expected", [
    ("Session 16 changed one thing", [1]),
    ("measured in this session's hour", [1]),
    ("ok line\nthe session-3 model\nsessions 2-3", [2, 3]),
    ("the SESSIONS before", [1]),
    ("@pytest.fixture(scope=\"session\")\ndef qapp(): ...", []),
    ("@pytest.fixture(scope='session')", []),
    ("a possession, obsessions and sessional_weights", []),
    ("measured on 2026-12-18 with version 0.5.0", []),
])
def test_session_wording_rule(text, expected):
    assert [number for number, _ in session_wording(text)] == expected


def test_no_development_session_wording_in_tracked_files():
    files = tracked_text_files()
    assert "README.md" in files, "the file listing should include README.md"
    hits = []
    for path in files:
        full = ROOT / path
        if not full.is_file():  # deleted in the working tree but still in the index
            continue
        text = full.read_text(encoding="utf-8", errors="replace")
        hits += [f"{path}:{number}: {line[:100]}" for number, line in session_wording(text)]
    assert not hits, ("development-session wording (use dates and versions instead):\n" + "\n".join(hits[:40])
                      + (f"\n... and {len(hits) - 40} more" if len(hits) > 40 else ""))
