"""The File > Open Recent list: (role, path) entries kept in QSettings, most recent first."""
from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

from PySide6 import QtCore, QtWidgets

MAX_RECENT_FILES = 10
RECENT_ROLES = {
    "source": "Source",
    "target": "Target",
    "map": "Map",
    "source_gt": "Source ground truth",
    "target_gt": "Target ground truth",
    "sym_gt": "Mirrored ground truth",
    "landmarks": "Landmarks",
}
"""What a recent file was opened as -> the label of its menu entry."""
SETTINGS_KEY = "recent_files"


class RecentFiles:
    """The recent files of `settings`, listed in `menu`; choosing an entry calls ``open_entry(role, path)``."""

    def __init__(self, settings: QtCore.QSettings, menu: QtWidgets.QMenu,
                 open_entry: Callable[[str, str], object]) -> None:
        self.settings = settings
        self.menu = menu
        self.open_entry = open_entry
        self.rebuild_menu()

    def entries(self) -> list[tuple[str, str]]:
        """(role, path) pairs, most recent first."""
        stored = self.settings.value(SETTINGS_KEY, []) or []
        if isinstance(stored, str):  # QSettings gives a lone string for a one-entry list
            stored = [stored]
        pairs = [tuple(entry.split("\t", 1)) for entry in stored if "\t" in entry]
        return [(role, path) for role, path in pairs if role in RECENT_ROLES]

    def remember(self, role: str, path) -> None:
        """Put `path` (opened as `role`) first, dropping its older entry and anything past MAX_RECENT_FILES."""
        if role not in RECENT_ROLES:
            raise ValueError(f"unknown recent-file role {role!r}")
        entry = (role, str(Path(path).resolve()))
        entries = [entry] + [item for item in self.entries() if item != entry]
        self.settings.setValue(SETTINGS_KEY, ["\t".join(item) for item in entries[:MAX_RECENT_FILES]])
        self.rebuild_menu()

    def clear(self) -> None:
        self.settings.setValue(SETTINGS_KEY, [])
        self.rebuild_menu()

    def rebuild_menu(self) -> None:
        self.menu.clear()
        entries = self.entries()
        for role, path in entries:
            action = self.menu.addAction(f"{RECENT_ROLES[role]}: {Path(path).name}")
            action.setStatusTip(path)
            action.triggered.connect(functools.partial(self._open, role, path))
        if entries:
            self.menu.addSeparator()
            self.menu.addAction("Clear List", self.clear)
        self.menu.setEnabled(bool(entries))

    def _open(self, role: str, path: str, _checked: bool = False) -> None:
        self.open_entry(role, path)
