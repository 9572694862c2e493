"""The match options dock: built from the command line's declaration and checked against MatchOptions."""
from __future__ import annotations

import dataclasses

import pytest

from matcher import MatchOptions

pytest.importorskip("pytestqt")
from app.options_dock import DOCK_OPTIONS, OptionsDock, check_dock_options  # noqa: E402


def like_match_options(**changed):
    """A dataclass with MatchOptions' fields and defaults, `changed` ones replaced or added."""
    defaults = {field.name: field.default for field in dataclasses.fields(MatchOptions)} | changed
    return dataclasses.make_dataclass("Options", [(name, object, dataclasses.field(default=value))
                                                  for name, value in defaults.items()])


def test_the_dock_follows_match_options():
    check_dock_options(MatchOptions)
    with pytest.raises(RuntimeError, match="features: the first choice must be the default 'descriptors'"):
        check_dock_options(like_match_options(features="descriptors"))
    with pytest.raises(RuntimeError, match="the spin box starts at 0"):
        check_dock_options(like_match_options(adapt_steps=5))
    renamed = {field.name: field.default for field in dataclasses.fields(MatchOptions) if field.name != "fuse"}
    without_fuse = dataclasses.make_dataclass("Options", [(name, object, dataclasses.field(default=value))
                                                          for name, value in renamed.items()])
    with pytest.raises(RuntimeError, match="fuse is not a field of Options"):
        check_dock_options(without_fuse)


def test_the_dock_starts_at_the_defaults_and_keeps_its_settings(qtbot, settings):
    dock = OptionsDock()
    qtbot.addWidget(dock)
    defaults = {field.name: field.default for field in dataclasses.fields(MatchOptions)}
    expected = {option.field: defaults[option.field] for option in DOCK_OPTIONS} | {"compare_c_only": True}
    assert dock.options() == expected
    for field, choices in (("features", ["learned", "descriptors"]), ("recovery", ["cq", "c"])):
        box = dock.widgets[field]
        assert [box.itemData(i) for i in range(box.count())] == choices

    dock.set_value("features", "descriptors")
    dock.set_value("adapt_steps", 7)
    dock.set_value("fast", True)
    assert not dock.widgets["wks_check"].isEnabled() and not dock.widgets["fuse"].isEnabled()
    dock.set_value("recovery", "c")
    assert dock.options()["compare_c_only"] is False, "the C-only map is only computed beside C+Q"
    dock.save(settings)
    reopened = OptionsDock()
    qtbot.addWidget(reopened)
    reopened.restore(settings)
    assert reopened.options() == dock.options()
    assert reopened.value("compare_c_only") is True and not reopened.widgets["wks_check"].isEnabled()
