"""The "Match options" dock: the matcher's options as widgets, built from the command line's declaration.

Each :class:`DockOption` names a :class:`matcher.MatchOptions` field. Its widget follows the field's entry in
:data:`matcher.cli.options.MATCH_OPTIONS` (a switch -> a check box, a choice -> a combo box over the same choices,
an integer -> a spin box from its minimum), so the dock and the command line cannot disagree on what an option
accepts; :func:`check_dock_options` checks the dock against ``MatchOptions`` itself (names and defaults). The
dock also holds the display option "Geodesic error". Its values persist in QSettings under ``match/<field>``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from PySide6 import QtCore, QtWidgets

from matcher.cli.options import CHOICE, INTEGER, MATCH_OPTIONS, SWITCH_OFF, SWITCH_ON, MatchOption


@dataclass(frozen=True)
class DockOption:
    """A ``MatchOptions`` field shown in the dock.

    label: the form row's label (check boxes carry their text instead); choices: (value, item text) pairs, for a
    choice; default: the dock's initial value when it differs from ``MatchOptions`` (None: the same); maximum: the
    largest value of an integer.
    """

    field: str
    label: str
    tip: str = ""
    choices: tuple[tuple[str, str], ...] = ()
    default: object = None
    maximum: int = 500


DOCK_OPTIONS: tuple[DockOption, ...] = (
    DockOption("features", "Features", choices=(("learned", "Learned (DiffusionNet)"),
                                                 ("descriptors", "Descriptors (WKS)"))),
    DockOption("recovery", "Recovery", choices=(("cq", "C + Q (orientation-aware)"), ("c", "C only"))),
    DockOption("refine", "ZoomOut refinement"),
    DockOption("adapt_steps", "Adaptation steps",
               tip="Test-time adaptation steps of the learned features on this pair (0 = off)"),
    DockOption("compare_c_only", "Also compute the C-only map", tip="Needed for the 'C vs C+Q disagreement' view",
               default=True),
    DockOption("fast", "Fast match",
               tip="About 3x faster: one refinement candidate, no WKS cross-check or fusion, one all-vertex "
                   "iteration. A map that is not self-consistent (often on shapes unlike the network's training "
                   "shapes) is made again with the full settings"),
    DockOption("wks_check", "Cross-check learned maps with WKS",
               tip="Also match with WKS descriptors and keep the map with the lower round-trip inconsistency "
                   "(catches shapes the network handles badly; about 0.4 s more)"),
    DockOption("fuse", "Fuse the candidate maps",
               tip="With the WKS cross-check: also fuse the kept map vertex by vertex with the other candidates "
                   "and keep the fused map when it ends more consistent (about 0.5 s more)"),
    DockOption("device", "Device", choices=(("auto", "Automatic (a CUDA GPU if there is one)"), ("cpu", "CPU"),
                                            ("cuda", "CUDA GPU")),
               tip="Where DiffusionNet, the nearest-neighbour queries and the soft maps run"),
)
"""The dock's options, top to bottom."""

CHECK_BOX_ONLY = {"compare_c_only": "set by what is shown (render --mode disagreement), not a command-line option"}
"""Dock options without a command-line option (:data:`matcher.cli.options.NOT_ON_COMMAND_LINE` says why)."""

_DECLARED: dict[str, MatchOption] = {option.field: option for option in MATCH_OPTIONS}


def _widget_kind(option: DockOption) -> str:
    """'check', 'combo' or 'spin': from the command-line declaration (check boxes for the dock-only options)."""
    declared = _DECLARED.get(option.field)
    if declared is None:
        return "check"
    return {SWITCH_ON: "check", SWITCH_OFF: "check", CHOICE: "combo", INTEGER: "spin"}[declared.kind]


def check_dock_options(options_class) -> None:
    """RuntimeError unless every dock option is a field of `options_class` (``MatchOptions``), a combo box offers
    exactly the declared choices, and each widget starts at the field's default (or at its stated dock default)."""
    fields = {field.name: field for field in dataclasses.fields(options_class)}
    problems = []
    for option in DOCK_OPTIONS:
        if option.field not in fields:
            problems.append(f"{option.field} is not a field of {options_class.__name__}")
            continue
        declared = _DECLARED.get(option.field)
        if declared is None and option.field not in CHECK_BOX_ONLY:
            problems.append(f"{option.field} is neither a command-line option nor listed in CHECK_BOX_ONLY")
        if declared is not None and declared.kind == CHOICE and \
                tuple(value for value, _ in option.choices) != declared.choices:
            problems.append(f"{option.field}: the dock's choices differ from {declared.flag}'s {declared.choices}")
        if option.default is not None and declared is not None:
            problems.append(f"{option.field}: a command-line option starts at the MatchOptions default")
        default = fields[option.field].default
        kind = _widget_kind(option)
        if option.default is None and kind == "combo" and default != option.choices[0][0]:
            problems.append(f"{option.field}: the first choice must be the default {default!r}")
        if option.default is None and kind == "spin" and default != declared.minimum:
            problems.append(f"{option.field}: the spin box starts at {declared.minimum}, the default is {default!r}")
    if problems:
        raise RuntimeError(f"options dock out of step with {options_class.__name__}: {'; '.join(problems)}")


class OptionsDock(QtWidgets.QDockWidget):
    """The dock: ``widgets[field]`` per option, the Match button and the geodesic-error box.

    Signals: ``match_requested()`` (the Match button), ``geodesic_error_toggled(bool)``.
    """

    match_requested = QtCore.Signal()
    geodesic_error_toggled = QtCore.Signal(bool)

    def __init__(self, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__("Match options", parent)
        self.setObjectName("options_dock")
        form = QtWidgets.QFormLayout()
        self.widgets: dict[str, QtWidgets.QWidget] = {}
        for option in DOCK_OPTIONS:
            widget = self._make_widget(option)
            if option.tip:
                widget.setToolTip(option.tip)
            self.widgets[option.field] = widget
            form.addRow("" if isinstance(widget, QtWidgets.QCheckBox) else option.label, widget)
        self.widgets["wks_check"].toggled.connect(self._update_enabled)
        self.widgets["fast"].toggled.connect(self._update_enabled)

        self.match_button = QtWidgets.QPushButton("Match (Ctrl+M)")
        self.match_button.clicked.connect(lambda _checked=False: self.match_requested.emit())
        form.addRow(self.match_button)
        self.geodesic_box = QtWidgets.QCheckBox("Geodesic error (heat method)")
        self.geodesic_box.setToolTip("Measure errors along the target surface, as the benchmarks do. The distances "
                                     "are computed in the background once per target and cached on disk.")
        self.geodesic_box.toggled.connect(self.geodesic_error_toggled)
        form.addRow(QtWidgets.QLabel("<b>Display</b>"))
        form.addRow("", self.geodesic_box)
        holder = QtWidgets.QWidget()
        holder.setLayout(form)
        self.setWidget(holder)

    @staticmethod
    def _make_widget(option: DockOption) -> QtWidgets.QWidget:
        kind = _widget_kind(option)
        declared = _DECLARED.get(option.field)
        if kind == "combo":
            box = QtWidgets.QComboBox()
            for value, text in option.choices:
                box.addItem(text, value)
            return box
        if kind == "spin":
            box = QtWidgets.QSpinBox()
            box.setRange(declared.minimum, option.maximum)
            box.setValue(declared.minimum)
            return box
        box = QtWidgets.QCheckBox(option.label)
        if option.default is not None:
            box.setChecked(bool(option.default))
        else:  # a flag that turns a field off leaves it on by default
            box.setChecked(declared.kind == SWITCH_OFF)
        return box

    # ------------------------------------------------------------------ values

    def value(self, field: str):
        widget = self.widgets[field]
        if isinstance(widget, QtWidgets.QComboBox):
            return widget.currentData()
        if isinstance(widget, QtWidgets.QSpinBox):
            return widget.value()
        return widget.isChecked()

    def set_value(self, field: str, value) -> None:
        widget = self.widgets[field]
        if isinstance(widget, QtWidgets.QComboBox):
            index = widget.findData(value)
            if index >= 0:
                widget.setCurrentIndex(index)
        elif isinstance(widget, QtWidgets.QSpinBox):
            widget.setValue(int(value))
        else:
            widget.setChecked(_as_bool(value))

    def options(self) -> dict:
        """Keyword options for ``matcher.match`` (with "Fast match" the matcher ignores the cross-check and fusion
        boxes: ``MatchOptions.fast``; the C-only map is computed only beside C+Q recovery)."""
        options = {option.field: self.value(option.field) for option in DOCK_OPTIONS}
        options["compare_c_only"] = options["compare_c_only"] and options["recovery"] == "cq"
        return options

    def _update_enabled(self, _checked: bool = False) -> None:
        """The cross-check box is live unless the fast preset is on; the fusion box only with the cross-check."""
        fast = self.value("fast")
        self.widgets["wks_check"].setEnabled(not fast)
        self.widgets["fuse"].setEnabled(not fast and self.value("wks_check"))

    # ------------------------------------------------------------------ settings

    def restore(self, settings: QtCore.QSettings) -> None:
        """Take the values stored by :meth:`save` (keeping the current value where none is stored)."""
        for option in DOCK_OPTIONS:
            stored = settings.value(f"match/{option.field}")
            if stored is not None:
                try:
                    self.set_value(option.field, stored)
                except (TypeError, ValueError):  # a hand-edited settings file: keep the default
                    pass
        self.geodesic_box.setChecked(_as_bool(settings.value("view/geodesic_error", False)))
        self._update_enabled()

    def save(self, settings: QtCore.QSettings) -> None:
        for option in DOCK_OPTIONS:
            settings.setValue(f"match/{option.field}", self.value(option.field))
        settings.setValue("view/geodesic_error", self.geodesic_box.isChecked())


def _as_bool(value) -> bool:
    """QSettings returns 'true'/'false' strings from INI files."""
    return value in (True, "true", "1", 1)
