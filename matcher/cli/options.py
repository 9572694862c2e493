"""The matcher's options on the command line, declared once for ``match``, ``batch``, ``evaluate`` and ``render``
(and read by the viewer's options dock).

Each :class:`MatchOption` names the :class:`matcher.MatchOptions` field it sets; every other field is listed in
:data:`NOT_ON_COMMAND_LINE` with the reason. :func:`check_against` compares both with
``dataclasses.fields(MatchOptions)`` and fails when a field is in neither, when a name is not a field, or when an
option does not fit its field's default; the tests run it, so a new knob cannot be forgotten. An option left off the
command line is not passed on at all: ``MatchOptions`` (and the pipeline's own rules, such as the fast preset's)
choose its value.

This module imports nothing heavy (``MatchOptions`` comes with the matcher, which imports torch), so that building
the parser, and reading the options back, stays fast.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass

from matcher.cli.common import integer_at_least, non_negative_number

__all__ = ["MatchOption", "MATCH_OPTIONS", "NOT_ON_COMMAND_LINE", "add_matcher_options", "matcher_options",
           "check_against"]

SWITCH_ON, SWITCH_OFF, CHOICE, INTEGER, NUMBER, TEXT = "switch-on", "switch-off", "choice", "integer", "number", "text"


@dataclass(frozen=True)
class MatchOption:
    """One command-line option of the matcher.

    kind: ``switch-on`` (the flag sets the field True), ``switch-off`` (the flag sets it False), ``choice`` (one of
    `choices`), ``integer`` (at least `minimum`), ``number`` (finite, >= 0) or ``text``.
    """

    field: str
    flag: str
    kind: str
    help: str
    choices: tuple[str, ...] = ()
    minimum: int = 0
    metavar: str | None = None

    def add_to(self, parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
        """Add this option to `parser` (destination: the field's name; default None, meaning 'not given')."""
        common = {"dest": self.field, "default": None, "help": self.help}
        if self.kind in (SWITCH_ON, SWITCH_OFF):
            parser.add_argument(self.flag, action="store_const", const=self.kind == SWITCH_ON, **common)
        elif self.kind == CHOICE:
            parser.add_argument(self.flag, choices=self.choices, **common)
        elif self.kind == INTEGER:
            parser.add_argument(self.flag, type=integer_at_least(self.minimum), metavar=self.metavar, **common)
        elif self.kind == NUMBER:
            parser.add_argument(self.flag, type=non_negative_number, metavar=self.metavar, **common)
        elif self.kind == TEXT:
            parser.add_argument(self.flag, metavar=self.metavar, **common)
        else:
            raise ValueError(f"{self.flag}: unknown option kind {self.kind!r}")


MATCH_OPTIONS: tuple[MatchOption, ...] = (
    MatchOption(
        "fast", "--fast", SWITCH_ON,
        "fast preset, ~3x faster: one refinement candidate, no WKS check (so no fusion), one all-vertex iteration; "
        "a learned map that is not self-consistent (round-trip inconsistency above 0.05) is made again with the "
        "default settings (README, Speed and Accuracy); --feature-weight given beside it wins"),
    MatchOption("refine", "--no-refine", SWITCH_OFF, "skip the ZoomOut refinement"),
    MatchOption("features", "--features", CHOICE, "learned DiffusionNet features (default) or WKS descriptors",
                choices=("learned", "descriptors")),
    MatchOption("recovery", "--recovery", CHOICE, "point-map recovery: orientation-aware C+Q (default) or C only",
                choices=("cq", "c")),
    MatchOption("adapt_steps", "--adapt", INTEGER, "test-time adaptation steps of the learned features (default 0)",
                minimum=0, metavar="N"),
    MatchOption("weights", "--weights", TEXT,
                "DiffusionNet weights file to use instead of the bundled one (with its .json and .sha256)",
                metavar="PT"),
    MatchOption("k", "--k", INTEGER, "Laplace-Beltrami eigenpairs per mesh", minimum=2, metavar="K"),
    MatchOption("k_init", "--k-init", INTEGER,
                "size of the initial functional map (default: 40 for learned features, 30 for WKS)",
                minimum=2, metavar="K"),
    MatchOption(
        "feature_weight", "--feature-weight", NUMBER,
        "weight of the features beside the spectral embedding in ZoomOut's point matching (default: 2 for WKS "
        "descriptors; learned features try 0 and 2 and keep the more consistent maps; 0: the spectral embedding "
        "alone)", metavar="W"),
    MatchOption(
        "wks_check", "--no-wks-check", SWITCH_OFF,
        "keep the learned map even when its round-trip inconsistency is high (default: such maps are checked "
        "against the WKS-descriptor map and the more consistent is kept)"),
    MatchOption(
        "fuse", "--no-fuse", SWITCH_OFF,
        "with the WKS check, keep the most consistent candidate map as it is (default: also fuse it vertex by "
        "vertex with the other candidates where their round trips are clearly shorter, and keep the fused map "
        "when it ends more consistent; README, Accuracy)"),
    MatchOption(
        "soft_maps", "--hard-maps", SWITCH_OFF,
        "fit ZoomOut's functional maps to nearest-neighbour point maps only (default: the learned candidate with "
        "features in its queries fits them to Sinkhorn-balanced soft maps; README, Accuracy)"),
    MatchOption(
        "device", "--device", CHOICE,
        "where DiffusionNet, the nearest-neighbour queries and the soft maps run: auto (default: a CUDA GPU when "
        "torch sees one, else the CPU), cpu, or cuda (an error when there is no GPU)",
        choices=("auto", "cpu", "cuda")),
)
"""The matcher's options of ``match``, ``batch``, ``evaluate`` and ``render``, in the order of their help."""

NOT_ON_COMMAND_LINE: dict[str, str] = {
    "k_conn": "size of Q; the bundled network's setting, not a user choice",
    "refine_k": "ZoomOut's final size follows the feature source (Python API only)",
    "mu": "regulariser weight tied to the feature source (Python API only)",
    "q_weight": "Q-term weight tied to the feature source (Python API only)",
    "compare_c_only": "set by what is shown: render --mode disagreement and the viewer's C-only box",
    "all_vertex_iterations": "set by the fast preset and the large-mesh rule (Python API only)",
    "zoomout_step": "set by the fast preset (Python API only)",
}
"""``MatchOptions`` fields with no command-line option, and why."""


def add_matcher_options(parser: argparse.ArgumentParser) -> None:
    """Add every option of :data:`MATCH_OPTIONS` to `parser`; read them back with :func:`matcher_options`."""
    for option in MATCH_OPTIONS:
        option.add_to(parser)


def matcher_options(args: argparse.Namespace) -> dict:
    """The options of :data:`MATCH_OPTIONS` given on the command line, as ``matcher.match`` keyword arguments
    (options not given are left out)."""
    values = {option.field: getattr(args, option.field) for option in MATCH_OPTIONS}
    return {name: value for name, value in values.items() if value is not None}


def check_against(options_class) -> None:
    """RuntimeError unless :data:`MATCH_OPTIONS` and :data:`NOT_ON_COMMAND_LINE` together name every field of
    `options_class` (``MatchOptions``) exactly once, and each option fits its field's default (a switch that
    turns a field on needs a False default, one that turns it off a True default, a choice its default among its
    choices)."""
    fields = {field.name: field for field in dataclasses.fields(options_class)}
    declared = [option.field for option in MATCH_OPTIONS] + list(NOT_ON_COMMAND_LINE)
    problems = []
    unknown = sorted(set(declared) - set(fields))
    if unknown:
        problems.append(f"not fields of {options_class.__name__}: {', '.join(unknown)}")
    missing = [name for name in fields if name not in declared]
    if missing:
        problems.append(f"neither on the command line nor in NOT_ON_COMMAND_LINE: {', '.join(missing)}")
    twice = sorted({name for name in declared if declared.count(name) > 1})
    if twice:
        problems.append(f"declared twice: {', '.join(twice)}")
    for option in MATCH_OPTIONS:
        if option.field not in fields:
            continue
        default = fields[option.field].default
        if option.kind == SWITCH_ON and default is not False:
            problems.append(f"{option.flag} turns {option.field} on, but its default is {default!r}")
        elif option.kind == SWITCH_OFF and default is not True:
            problems.append(f"{option.flag} turns {option.field} off, but its default is {default!r}")
        elif option.kind == CHOICE and default not in option.choices:
            problems.append(f"{option.flag}: the default {default!r} of {option.field} is not one of its choices")
    if problems:
        raise RuntimeError(f"match options out of step with {options_class.__name__}: {'; '.join(problems)}")
