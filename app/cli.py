"""Command-line entry points of the viewer: ``view`` and ``render`` sub-commands, and `run_gui`.

``render`` draws off-screen and never imports Qt, so it runs without a display; it takes the matcher's options
(:mod:`matcher.cli.options`) like ``match``. Handlers return the exit codes of :mod:`matcher.cli.common`: 0 success,
2 bad input (one ``corrview: error: ...`` line on stderr), 130 interrupted.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from matcher.cli.common import EXIT_OK, PROG, reports_errors, warning
from matcher.cli.options import MATCH_OPTIONS, add_matcher_options, matcher_options

SAMPLES = Path(__file__).resolve().parents[1] / "resources" / "samples"
SAMPLE_PAIR = ("creature_a.off", "creature_b.off")
RENDER_MODES = ("color", "texture", "error", "flips", "mirror", "disagreement", "confidence")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``view`` and ``render`` to an argparse sub-parser group (handlers via ``set_defaults(func=...)``)."""
    view = subparsers.add_parser(
        "view", help="open SOURCE and TARGET (or a row of a batch summary.csv) in the viewer window",
        description="Open the pair in the CorrView window. Without --map (or --summary) it is matched on start, "
        "unless --no-match is given or the viewer kept the map of an earlier match of the pair with the same "
        "options; with --map it is never matched unasked.")
    _add_pair_arguments(view, optional_pair=True)
    view.add_argument("--no-match", action="store_true", help="open the pair without matching it")
    view.add_argument("--summary", metavar="summary.csv",
                      help="a batch run's summary: open the pair of one of its rows with its map (instead of "
                      "SOURCE TARGET)")
    view.add_argument("--row", type=int, metavar="N",
                      help="with --summary: the row to open (1 = the first pair; default: the matched pair with "
                      "the highest round-trip inconsistency)")
    view.set_defaults(func=_run_view)

    render = subparsers.add_parser(
        "render", help="write a PNG of the matched pair without opening a window",
        description="Draw SOURCE and TARGET side by side off-screen (no display needed) and write FIG.png. "
        "Without --map the pair is matched first.")
    _add_pair_arguments(render)
    render.add_argument("--mode", choices=RENDER_MODES, default="color",
                        help="what to paint: color/texture transfer, error vs --gt, orientation flips, "
                        "mirrored gt (--sym), C vs C+Q disagreement, local confidence (round-trip or seam distance; "
                        "default: color)")
    render.add_argument("--size", type=_window_size, default=(1600, 800), metavar="WxH",
                        help="image size in pixels (default 1600x800)")
    render.add_argument("-o", "--output", required=True, metavar="FIG.png", help="output PNG file")
    add_matcher_options(render.add_argument_group("match options (without --map)"))
    render.set_defaults(func=_run_render)


def _add_pair_arguments(parser: argparse.ArgumentParser, optional_pair: bool = False) -> None:
    count = "?" if optional_pair else None
    parser.add_argument("source", metavar="SOURCE", nargs=count, help="source mesh (.off .obj .ply .stl)")
    parser.add_argument("target", metavar="TARGET", nargs=count, help="target mesh")
    parser.add_argument("--map", metavar="FILE", help="correspondence file (.txt .npy .mat .map)")
    parser.add_argument("--gt", nargs=2, metavar=("A.vts", "B.vts"), help="ground truth of source and target")
    parser.add_argument("--sym", metavar="A.sym.vts", help="mirrored ground truth of the source")
    parser.add_argument("--landmarks", metavar="FILE",
                        help="landmark pairs ('source_vertex target_vertex' per line, 0-based); without --map the "
                        "pair is matched with them")


def _window_size(text: str) -> tuple[int, int]:
    width, sep, height = text.lower().partition("x")
    try:
        size = (int(width), int(height))
    except ValueError:
        size = (0, 0)
    if not sep or min(size) < 16 or max(size) > 8192:
        raise argparse.ArgumentTypeError(f"'{text}' is not a size like 1600x800 (16 to 8192 pixels a side)")
    return size


def _load_pair_state(args: argparse.Namespace):
    """PairState with the meshes, map (if given) and ground truth named on the command line."""
    from app.state import PairState, Side

    state = PairState()
    state.load_mesh(Side.SOURCE, args.source)
    state.load_mesh(Side.TARGET, args.target)
    if args.map:
        state.load_map(args.map)
    if args.gt:
        state.load_ground_truth(*args.gt)
    if args.sym:
        state.load_symmetric_ground_truth(args.sym)
    if args.landmarks:
        state.landmarks.load(args.landmarks)
    return state


class _StageLines:
    """``progress(stage, fraction)`` callback printing one stderr line each time the stage changes."""

    def __init__(self) -> None:
        self.stage: str | None = None

    def __call__(self, stage: str, fraction: float) -> None:
        if stage != self.stage:
            print(f"[{round(100 * fraction):3d}%] {stage}", file=sys.stderr, flush=True)
            self.stage = stage


@reports_errors
def _run_render(args: argparse.Namespace) -> int:
    from app.rendering import render_pair
    from app.state import ViewMode

    output = Path(args.output)
    if output.suffix.lower() != ".png":
        raise ValueError(f"{output}: the figure is written as PNG, name it *.png")
    if not output.parent.is_dir():
        raise ValueError(f"{output}: output folder {output.parent} does not exist")
    mode = ViewMode(args.mode)
    options = matcher_options(args)
    if args.map and mode is ViewMode.DISAGREEMENT:
        raise ValueError("--mode disagreement compares the C-only and C+Q maps of a match: leave out --map")
    if args.map and options:
        given = ", ".join(option.flag for option in MATCH_OPTIONS if option.field in options)
        raise ValueError(f"{given}: match options apply only when the pair is matched, not with --map")
    if args.map and args.landmarks:
        raise ValueError("--landmarks: landmarks apply only when the pair is matched, not with --map")
    state = _load_pair_state(args)
    if not state.has_map:
        from matcher import match

        options["compare_c_only"] = mode is ViewMode.DISAGREEMENT
        if len(state.landmarks):
            options["landmarks"] = state.landmarks.pairs()
        correspondence = match(state.source, state.target, progress=_StageLines(), **options)
        for message in correspondence.warnings:
            warning(message)
        state.set_correspondence(correspondence, landmarks=options.get("landmarks"))
    if mode not in state.available_modes():
        needs = {ViewMode.ERROR: "--gt A.vts B.vts", ViewMode.MIRROR: "--gt A.vts B.vts and --sym A.sym.vts"}
        raise ValueError(f"--mode {mode.value} needs {needs.get(mode, 'a correspondence')}")
    path = render_pair(state, output, mode, args.size)
    from app.modes import pair_style

    summary = pair_style(state, mode).summary
    print(f"wrote {path}" + (f" ({summary})" if summary else ""))
    return EXIT_OK


@reports_errors
def _run_view(args: argparse.Namespace) -> int:
    resolve_view_arguments(args)
    return _run_window(lambda window: _open_from_args(window, args))


def resolve_view_arguments(args: argparse.Namespace) -> argparse.Namespace:
    """Check the ``view`` arguments before any window opens (ValueError with one line) and fill SOURCE, TARGET and
    --map from a --summary row (``args.summary_note`` then describes the row)."""
    args.summary_note = None
    if args.summary is not None:
        if args.source is not None or args.map:
            raise ValueError("--summary names the pair and its map: leave out SOURCE, TARGET and --map")
        row = summary_row(args.summary, args.row)
        args.source, args.target, args.map = row.source, row.target, row.map
        args.summary_note = row.describe()
    elif args.row is not None:
        raise ValueError("--row chooses a row of --summary summary.csv")
    elif args.source is None or args.target is None:
        raise ValueError("name SOURCE and TARGET (or --summary summary.csv)")
    if args.map and args.no_match:
        raise ValueError("--no-match: a pair with --map is never matched; leave out one of them")
    for path in (args.source, args.target, *([args.map] if args.map else [])):
        if not Path(path).is_file():
            raise ValueError(f"{path}: no such file")
    return args


def _open_from_args(window, args: argparse.Namespace) -> None:
    """Fill the window from the ``view`` arguments; match only when no map was named, --no-match is absent and no
    map of an earlier match with the same options was kept (`app.map_cache`), and say so in the status."""
    from app.state import Side

    opened = window.open_mesh(Side.SOURCE, args.source) and window.open_mesh(Side.TARGET, args.target)
    if args.map:
        window.open_map(args.map)
    if args.gt:
        window.open_vts(Side.SOURCE, args.gt[0])
        window.open_vts(Side.TARGET, args.gt[1])
    if args.sym:
        window.open_symmetric_ground_truth(args.sym)
    landmarks = bool(args.landmarks) and window.open_landmarks(args.landmarks)
    note = args.summary_note
    if note and window.state.has_map:
        window.report(f"Opened {note}")
    if args.map or args.no_match or not opened or window.state.has_map:
        return
    if not landmarks and window.open_cached_map():   # matched before with these options: shown, not redone
        return
    if landmarks:
        window.rematch()
    else:
        window.start_match()
    if window.is_matching:
        window.report(f"Matching {Path(args.source).name} -> {Path(args.target).name}"
                      f"{' with the landmarks' if landmarks else ''} (no --map given; view --no-match opens a pair "
                      "without matching)...")


@dataclass(frozen=True)
class SummaryRow:
    """One pair of a batch ``summary.csv``: its 1-based row number, mesh paths, map path, inconsistency (NaN when
    not given) and the whole row."""

    number: int
    source: Path
    target: Path
    map: Path
    inconsistency: float
    fields: dict

    def describe(self) -> str:
        inconsistency = "" if math.isnan(self.inconsistency) else f", round-trip inconsistency {self.inconsistency:.3f}"
        return f"row {self.number} of the summary: {self.fields.get('pair', self.map.name)}{inconsistency}"


def summary_row(path, row: int | None = None) -> SummaryRow:
    """The pair of row ``row`` (1-based; None: the ``ok`` row of highest inconsistency) of a batch summary.csv
    (:data:`matcher.cli.batch.SUMMARY_COLUMNS`); its map lies beside the summary. ValueError on a file that is not a
    summary, a row out of range, a failed pair or no matched pair."""
    import csv

    from matcher.cli.batch import SUMMARY_COLUMNS

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        with path.open(newline="", encoding="utf-8") as stream:
            reader = csv.DictReader(stream)
            missing = [name for name in ("source", "target", "map", "status", "inconsistency")
                       if name not in (reader.fieldnames or ())]
            rows = list(reader)
    except (UnicodeDecodeError, csv.Error) as error:
        raise ValueError(f"{path}: not a readable CSV file ({error})") from None
    if missing:
        raise ValueError(f"{path}: not a batch summary (no column {', '.join(missing)}; a summary has "
                         f"{','.join(SUMMARY_COLUMNS)})")
    if not rows:
        raise ValueError(f"{path}: the summary has no rows")

    def inconsistency(fields: dict) -> float:
        try:
            return float(fields.get("inconsistency") or "nan")
        except ValueError:
            return float("nan")

    if row is None:
        matched = [(inconsistency(fields), number) for number, fields in enumerate(rows, 1)
                   if fields.get("status") == "ok" and not math.isnan(inconsistency(fields))]
        if not matched:
            raise ValueError(f"{path}: no matched pair (status ok) to open; choose one with --row")
        row = max(matched)[1]
    if not 1 <= row <= len(rows):
        raise ValueError(f"--row {row}: {path} has rows 1 to {len(rows)}")
    fields = rows[row - 1]
    if fields.get("status") != "ok":
        raise ValueError(f"--row {row}: that pair failed in the batch ({fields.get('error') or 'no map'})")
    return SummaryRow(row, Path(fields["source"]), Path(fields["target"]), path.parent / fields["map"],
                      inconsistency(fields), dict(fields))


def open_samples(window) -> None:
    """Load the bundled sample pair (with its ground truth) and start matching it in the worker."""
    from app.state import Side

    source, target = (SAMPLES / name for name in SAMPLE_PAIR)
    if not (source.is_file() and target.is_file()):
        window.report_error(f"the bundled samples are missing from {SAMPLES}")
        return
    if window.open_mesh(Side.SOURCE, source) and window.open_mesh(Side.TARGET, target):
        window.start_match()


def run_gui(argv: list[str] | None = None) -> int:
    """Open the window on the bundled sample pair, matched on start (what ``main.py`` runs without a
    sub-command). `argv` goes to QApplication (Qt options such as -platform)."""
    return _run_window(open_samples, argv)


def _run_window(populate, argv: list[str] | None = None) -> int:
    from PySide6 import QtCore, QtWidgets

    from app.main_window import APPLICATION_NAME, MainWindow, install_excepthook

    QtCore.QCoreApplication.setOrganizationName(APPLICATION_NAME)
    QtCore.QCoreApplication.setApplicationName(APPLICATION_NAME)
    application = QtWidgets.QApplication.instance() or QtWidgets.QApplication([PROG, *(argv or [])])
    window = MainWindow()
    install_excepthook(window)
    window.match_job.prepare()
    window.show()
    window.when_drawn(lambda: populate(window))   # the window drawn first, then the (maybe large) files loaded
    return application.exec()
