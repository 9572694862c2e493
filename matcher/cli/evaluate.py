"""The ``evaluate`` sub-command: the matcher on a benchmark's test pairs (:mod:`matcher.benchmark.evaluation`).

Declaring it imports only the dataset list; the evaluation (matplotlib, the matcher, torch) is imported when the
command runs.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from matcher.benchmark.datasets import DATASETS, get_dataset
from matcher.cli.common import EXIT_BAD_INPUT, EXIT_OK, EXIT_PAIRS_FAILED, describe, error, reports_errors
from matcher.cli.options import add_matcher_options, matcher_options

__all__ = ["register", "run_evaluate", "default_data_root"]

SUMMARY = "score the matcher on a benchmark dataset (protocol of docs: mean geodesic error x100, flips)"


def default_data_root() -> Path:
    """$CORRVIEW_DATA, else the ``shared/data`` folder beside the repository."""
    configured = os.environ.get("CORRVIEW_DATA")
    return Path(configured) if configured else Path(__file__).resolve().parents[3] / "shared" / "data"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``evaluate`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "evaluate",
        help=SUMMARY,
        description="Run the matcher on the test pairs of a benchmark and report the mean geodesic error "
        "(x100, normalised by sqrt(area) of the target, heat-method geodesics), the median, the flipped pairs "
        "and the time per pair. Writes per_pair.csv, summary.json and pck.png.",
    )
    parser.add_argument("--dataset", required=True, help=f"one of {', '.join(DATASETS)}")
    parser.add_argument(
        "--data",
        type=Path,
        default=default_data_root(),
        help="folder holding the dataset folders (default: $CORRVIEW_DATA or ../shared/data)",
    )
    parser.add_argument("--pairs", type=int, default=None,
                        help="evaluate only N protocol pairs, spread evenly over the protocol's list")
    parser.add_argument("--only", type=Path, default=None, metavar="FILE",
                        help="evaluate only the pairs named in FILE: 'source target' per line, or the source and "
                        "target columns of an earlier run's per_pair.csv (with --only-unreliable: its rows whose "
                        "map was judged unreliable)")
    parser.add_argument("--only-unreliable", action="store_true",
                        help="with --only PER_PAIR_CSV: only the rows with reliable = 0")
    parser.add_argument("--landmarks", type=int, default=0, metavar="N",
                        help="match each pair with N ground-truth landmark pairs, spread over the source by "
                        "farthest-point sampling (seed 0, the same every run; default 0: none)")
    parser.add_argument("--landmark-placement", choices=("farthest", "suggested"), default="farthest",
                        help="how the --landmarks are placed: 'farthest' (default) all at once by farthest-point "
                        "sampling; 'suggested' one at a time where the map is least trustworthy, as the viewer's "
                        "Suggest Next Landmark does (match, add the ground-truth pair of the suggested vertex, match "
                        "again), scoring the map after every landmark")
    parser.add_argument("--landmark-steps", default="", metavar="K,K,...",
                        help="with --landmarks N: also score the maps with the first K < N landmarks (e.g. 0,1,3; "
                        "landmark_steps.csv and the summary's by_landmark_count)")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: runs/evaluate/<dataset>)")
    add_matcher_options(parser)
    parser.set_defaults(func=run_evaluate)


def read_pair_names(path: Path, *, unreliable: bool = False) -> list[tuple[str, str]]:
    """The (source, target) names of a pairs file: 'source target' per line ('#' comments), or a CSV with a header
    naming ``source`` and ``target`` columns (an earlier run's per_pair.csv; ``unreliable``: only its rows whose
    ``reliable`` column is 0). Raises ValueError for a file that names no pair or a line without two names."""
    import csv

    text = path.read_text()
    first = text.lstrip().splitlines()[0] if text.strip() else ""
    if first.startswith("source,"):
        rows = list(csv.DictReader(text.splitlines()))
        if unreliable:
            if "reliable" not in rows[0]:
                raise ValueError(f"{path}: no 'reliable' column for --only-unreliable")
            rows = [row for row in rows if row["reliable"] == "0"]
            if not rows:
                raise ValueError(f"{path}: no row with reliable = 0")
        names = [(row["source"], row["target"]) for row in rows]
    else:
        if unreliable:
            raise ValueError(f"{path}: --only-unreliable needs a per_pair.csv (a 'source,target,...' header)")
        names = []
        for number, line in enumerate(text.splitlines(), start=1):
            fields = line.split("#", 1)[0].split()
            if not fields:
                continue
            if len(fields) != 2:
                raise ValueError(f"{path}, line {number}: expected 'source target', got {line.strip()!r}")
            names.append((fields[0], fields[1]))
    if not names:
        raise ValueError(f"{path}: no pairs named")
    return names


@reports_errors
def run_evaluate(args: argparse.Namespace) -> int:
    """Handler of ``evaluate``: 0 when it ran, 2 for a bad dataset, data folder or --pairs, 1 when the evaluation
    itself failed (a missing shape or ground-truth file, ...)."""
    try:
        spec = get_dataset(args.dataset)
    except ValueError as exception:
        error(describe(exception))
        return EXIT_BAD_INPUT
    if not spec.folder(args.data).is_dir():
        error(f"{spec.folder(args.data)}: dataset folder not found (set --data)")
        return EXIT_BAD_INPUT
    if args.pairs is not None and args.pairs < 1:
        error(f"--pairs must be at least 1, got {args.pairs}")
        return EXIT_BAD_INPUT
    if args.landmarks < 0:
        error(f"--landmarks must be at least 0, got {args.landmarks}")
        return EXIT_BAD_INPUT
    try:
        steps = sorted({int(text) for text in args.landmark_steps.split(",") if text.strip()})
    except ValueError:
        error(f"--landmark-steps must be comma-separated integers, got {args.landmark_steps!r}")
        return EXIT_BAD_INPUT
    if any(count < 0 or count >= args.landmarks for count in steps):
        error(f"--landmark-steps must lie in [0, {args.landmarks}) (below --landmarks), got {args.landmark_steps}")
        return EXIT_BAD_INPUT
    only = None
    if args.only_unreliable and args.only is None:
        error("--only-unreliable needs --only PER_PAIR_CSV")
        return EXIT_BAD_INPUT
    if args.only is not None:
        try:
            only = read_pair_names(args.only, unreliable=args.only_unreliable)
        except (ValueError, OSError) as exception:
            error(describe(exception))
            return EXIT_BAD_INPUT
    options = matcher_options(args)
    out_dir = args.out if args.out is not None else Path("runs") / "evaluate" / spec.name

    from matcher.benchmark import evaluation

    try:
        evaluation.evaluate(spec.name, args.data, pairs=args.pairs, out_dir=out_dir, match_options=options,
                            landmarks=args.landmarks, placement=args.landmark_placement, steps=steps,
                            only=only)
    except (ValueError, OSError) as exception:
        error(describe(exception))
        return EXIT_PAIRS_FAILED
    return EXIT_OK
