"""Landmark pairs placed in the viewer, as a model without widgets: placing, moving, deleting, undo, files.

A landmark pairs source vertex ``source_vertex`` with target vertex ``target_vertex`` (user numbering, 0-based): the
pairs ``matcher.match(..., landmarks=...)`` takes and the landmark files of `matcher.io.landmarks` hold. Each
landmark has a number (shown beside it on both meshes, in its own colour, `landmark_color`); numbers are not reused
after a deletion, so a number always means the same landmark while the pair stays open.

Placing (`LandmarkSet.click`, what a click on a view does in landmark mode): the first click on either mesh leaves a
**pending** half (drawn on that mesh only), a click on the other mesh completes the pair; a second click on the same
mesh moves the pending half instead. **Moving**: `start_move` arms the selected landmark, and the next click on a
mesh moves that landmark's end on that mesh. A pick can become a landmark (`accept_pick`: the pick's vertex and its
mapped partner) or the start of one (`set_partner_of_pick`: the clicked vertex is kept, the next click on the other
mesh gives its partner). Every change of the pairs can be undone and redone (`undo`, `redo`); undo first drops a
pending half. One vertex belongs to at most one landmark: a pair that would give a vertex a second partner is
refused with a one-line ValueError naming the landmark that holds it.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from app.state import Side

MAX_UNDO = 100
PALETTE = (
    (230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180), (70, 240, 240),
    (240, 50, 230), (170, 110, 40), (0, 128, 128), (128, 0, 0), (255, 225, 25), (0, 0, 128),
)
"""Landmark colours, by number (cycled): distinct hues that read on the colour-transfer maps."""


def landmark_color(number: int) -> tuple[int, int, int]:
    """The RGB colour (0-255) of landmark `number` (1-based), the same on both meshes."""
    return PALETTE[(int(number) - 1) % len(PALETTE)]


@dataclass(frozen=True)
class Landmark:
    number: int
    source_vertex: int
    target_vertex: int

    def vertex(self, side: Side) -> int:
        return self.source_vertex if Side(side) is Side.SOURCE else self.target_vertex


@dataclass(frozen=True)
class PendingLandmark:
    """Half a landmark: `vertex` clicked on `side`, waiting for its partner on the other mesh."""

    side: Side
    vertex: int


class LandmarkSet:
    """The landmarks of the loaded pair. ``on_change()`` is called after every change (pairs, pending half,
    selection, mode); `reset` sets the vertex counts of the meshes (None while a mesh is missing)."""

    def __init__(self, on_change: Callable[[], None] | None = None) -> None:
        self.on_change = on_change
        self.n_source: int | None = None
        self.n_target: int | None = None
        self.landmarks: tuple[Landmark, ...] = ()
        self.pending: PendingLandmark | None = None
        self.selected: int | None = None
        self.moving = False
        self.active = False
        self._next_number = 1
        self._undo: list[tuple[tuple[Landmark, ...], int]] = []
        self._redo: list[tuple[tuple[Landmark, ...], int]] = []

    # ------------------------------------------------------------------ state

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change()

    def reset(self, n_source: int | None, n_target: int | None) -> None:
        """New meshes: every landmark, the pending half and the undo history go."""
        self.n_source, self.n_target = n_source, n_target
        self.landmarks, self.pending, self.selected, self.moving = (), None, None, False
        self._next_number = 1
        self._undo.clear()
        self._redo.clear()
        self._changed()

    def __len__(self) -> int:
        return len(self.landmarks)

    def __iter__(self):
        return iter(self.landmarks)

    def pairs(self) -> np.ndarray:
        """The complete landmarks as an (L, 2) int64 array (source vertex, target vertex), in number order."""
        return np.array([(lm.source_vertex, lm.target_vertex) for lm in self.landmarks], dtype=np.int64
                        ).reshape(-1, 2)

    def get(self, number: int) -> Landmark:
        for landmark in self.landmarks:
            if landmark.number == number:
                return landmark
        raise ValueError(f"there is no landmark {number}")

    @property
    def can_undo(self) -> bool:
        return self.pending is not None or bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def set_active(self, active: bool) -> None:
        """Landmark mode on or off (off drops the pending half and the armed move)."""
        self.active = bool(active)
        if not self.active:
            self.pending, self.moving = None, False
        self._changed()

    def select(self, number: int | None) -> None:
        """Select a landmark (None: none); a selection change disarms a move."""
        if number is not None:
            self.get(number)
        if number != self.selected:
            self.moving = False
        self.selected = number
        self._changed()

    # ------------------------------------------------------------------ edits

    def _require_meshes(self) -> tuple[int, int]:
        if self.n_source is None or self.n_target is None:
            raise ValueError("open both meshes before placing landmarks")
        return self.n_source, self.n_target

    def _check_vertex(self, side: Side, vertex: int) -> int:
        counts = dict(zip((Side.SOURCE, Side.TARGET), self._require_meshes()))
        vertex, n = int(vertex), counts[Side(side)]
        if not 0 <= vertex < n:
            raise ValueError(f"vertex {vertex} is not on the {Side(side).value} mesh ({n} vertices)")
        return vertex

    def _check_free(self, side: Side, vertex: int, ignore: int | None = None) -> None:
        for landmark in self.landmarks:
            if landmark.number != ignore and landmark.vertex(side) == vertex:
                raise ValueError(f"{Side(side).value} vertex {vertex} already belongs to landmark {landmark.number} "
                                 "(a vertex can have one partner: move or delete that landmark)")

    def _commit(self, landmarks: tuple[Landmark, ...], next_number: int | None = None) -> None:
        self._undo.append((self.landmarks, self._next_number))
        del self._undo[:-MAX_UNDO]
        self._redo.clear()
        self.landmarks = landmarks
        if next_number is not None:
            self._next_number = next_number
        numbers = {landmark.number for landmark in landmarks}
        if self.selected not in numbers:
            self.selected, self.moving = None, False

    def add(self, source_vertex: int, target_vertex: int) -> Landmark:
        """A new landmark (selected); ValueError when a vertex is out of range or already in a landmark."""
        source_vertex = self._check_vertex(Side.SOURCE, source_vertex)
        target_vertex = self._check_vertex(Side.TARGET, target_vertex)
        self._check_free(Side.SOURCE, source_vertex)
        self._check_free(Side.TARGET, target_vertex)
        landmark = Landmark(self._next_number, source_vertex, target_vertex)
        self._commit(self.landmarks + (landmark,), self._next_number + 1)
        self.pending, self.selected, self.moving = None, landmark.number, False
        self._changed()
        return landmark

    def move(self, number: int, side: Side, vertex: int) -> Landmark:
        """Put landmark `number`'s end on `side` at `vertex`."""
        side, old = Side(side), self.get(number)
        vertex = self._check_vertex(side, vertex)
        self._check_free(side, vertex, ignore=number)
        moved = replace(old, **{f"{side.value}_vertex": vertex})
        self._commit(tuple(moved if lm.number == number else lm for lm in self.landmarks))
        self.selected, self.moving = number, False
        self._changed()
        return moved

    def delete(self, number: int | None = None) -> Landmark:
        """Delete landmark `number` (default: the selected one)."""
        number = self.selected if number is None else number
        if number is None:
            raise ValueError("select the landmark to delete first")
        landmark = self.get(number)
        self._commit(tuple(lm for lm in self.landmarks if lm.number != number))
        self._changed()
        return landmark

    def clear(self) -> None:
        if self.landmarks or self.pending:
            if self.landmarks:
                self._commit(())
            self.pending = None
            self._changed()

    def set_pairs(self, pairs) -> None:
        """Replace every landmark by `pairs` ((L, 2) source, target; checked with matcher.io.landmarks), numbered
        from 1; undoable."""
        from matcher.io.landmarks import validate_landmarks

        n_source, n_target = self._require_meshes()
        checked = validate_landmarks(pairs, n_source, n_target)
        landmarks = tuple(Landmark(k + 1, int(i), int(j)) for k, (i, j) in enumerate(checked.tolist()))
        self._commit(landmarks, len(landmarks) + 1)
        self.pending, self.selected, self.moving = None, None, False
        self._changed()

    def undo(self) -> bool:
        """Drop the pending half, or undo the last change of the pairs; False when there is nothing to undo."""
        if self.pending is not None:
            self.pending = None
        elif self._undo:
            self._redo.append((self.landmarks, self._next_number))
            self.landmarks, self._next_number = self._undo.pop()
        else:
            return False
        self._after_history_step()
        return True

    def redo(self) -> bool:
        if not self._redo:
            return False
        self._undo.append((self.landmarks, self._next_number))
        self.landmarks, self._next_number = self._redo.pop()
        self._after_history_step()
        return True

    def _after_history_step(self) -> None:
        if self.selected not in {landmark.number for landmark in self.landmarks}:
            self.selected = None
        self.moving = False
        self._changed()

    # ------------------------------------------------------------------ clicks

    def start_move(self, number: int | None = None) -> Landmark:
        """Arm a move of landmark `number` (default: the selected one): the next `click` moves its end on the
        mesh clicked."""
        number = self.selected if number is None else number
        if number is None:
            raise ValueError("select the landmark to move first")
        landmark = self.get(number)
        self.selected, self.moving, self.pending = number, True, None
        self._changed()
        return landmark

    def click(self, side: Side, vertex: int) -> str:
        """What a click on `vertex` of `side` does in landmark mode (module docstring); returns a one-line
        description of it for the status bar."""
        side = Side(side)
        vertex = self._check_vertex(side, vertex)
        other = Side.TARGET if side is Side.SOURCE else Side.SOURCE
        if self.moving and self.selected is not None:
            moved = self.move(self.selected, side, vertex)
            return f"Landmark {moved.number} moved: {side.value} vertex {vertex}"
        if self.pending is not None and self.pending.side is other:
            ends = {self.pending.side: self.pending.vertex, side: vertex}
            landmark = self.add(ends[Side.SOURCE], ends[Side.TARGET])
            return f"Landmark {landmark.number}: source {landmark.source_vertex} <-> target {landmark.target_vertex}"
        self._check_free(side, vertex)
        self.pending = PendingLandmark(side, vertex)
        self.moving = False
        self._changed()
        return f"Landmark {self._next_number}: {side.value} vertex {vertex}; now click its partner on the " \
               f"{other.value}"

    @property
    def next_number(self) -> int:
        """The number the next new landmark gets (the pending half is drawn with it)."""
        return self._next_number

    def accept_pick(self, pick) -> Landmark:
        """Turn a pick (`app.state.Pick`) into a landmark: its vertex and the partner the map gave it."""
        if pick.source_vertex < 0 or pick.target_vertex < 0:
            raise ValueError(f"pick {pick.number} has no partner yet: match first, or use 'set its partner'")
        return self.add(pick.source_vertex, pick.target_vertex)

    def set_partner_of_pick(self, pick) -> PendingLandmark:
        """The pick's partner is wrong: keep the vertex clicked, turn on landmark mode and wait for the partner."""
        return self.start_at(pick.side, pick.source_vertex if Side(pick.side) is Side.SOURCE else pick.target_vertex)

    def start_at(self, side: Side, vertex: int) -> PendingLandmark:
        """Turn on landmark mode with a pending half at `vertex` of `side`: the next click on the other mesh gives
        its partner."""
        vertex = self._check_vertex(side, vertex)
        self._check_free(side, vertex)
        self.active, self.moving = True, False
        self.pending = PendingLandmark(Side(side), vertex)
        self._changed()
        return self.pending

    # ------------------------------------------------------------------ files

    def load(self, path: os.PathLike | str) -> int:
        """Replace the landmarks by those of a landmark file (``.txt`` or the picks' ``.csv``; raises
        matcher.io.landmarks.LandmarkFileError with a one-line message); returns how many were read."""
        from matcher.io.landmarks import read_landmarks

        n_source, n_target = self._require_meshes()
        self.set_pairs(read_landmarks(path, n_source, n_target))
        return len(self.landmarks)

    def save(self, path: os.PathLike | str) -> Path:
        """Write the landmarks as a landmark file (``.txt``: header, ``source_vertex target_vertex`` per line)."""
        from matcher.io.landmarks import write_landmarks

        path = Path(path)
        if path.suffix.lower() == ".csv":
            raise ValueError(f"{path.name}: landmarks are saved as text (.txt, source_vertex target_vertex per line)")
        if not self.landmarks:
            raise ValueError("no landmarks to save: place some first (landmark mode, L)")
        n_source, n_target = self._require_meshes()
        return write_landmarks(path, self.pairs(), n_source, n_target)

    # ------------------------------------------------------------------ display

    def markers(self, side: Side) -> tuple[list[int], list[str], list[tuple[int, int, int]]]:
        """What a view of `side` draws: vertices, labels and colours of the landmarks (and of the pending half
        when it lies on that side)."""
        side = Side(side)
        vertices = [lm.vertex(side) for lm in self.landmarks]
        labels = [f"L{lm.number}" for lm in self.landmarks]
        colors = [landmark_color(lm.number) for lm in self.landmarks]
        if self.pending is not None and self.pending.side is side:
            vertices.append(self.pending.vertex)
            labels.append(f"L{self._next_number}?")
            colors.append(landmark_color(self._next_number))
        return vertices, labels, colors

    def describe(self, landmark: Landmark) -> str:
        return f"L{landmark.number}  S {landmark.source_vertex} <-> T {landmark.target_vertex}"
