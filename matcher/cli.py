"""Command-line sub-commands of the matcher: ``match``, ``batch`` and ``info``.

``register(subparsers)`` adds them (and ``train`` / ``evaluate`` when ``matcher.learning.training`` /
``matcher.benchmark.evaluation`` exist; those modules, which import torch and matplotlib, are imported only when
their command is parsed) to an argparse sub-parser group; each handler returns the exit code:
0 success, 1 some batch pairs failed, 2 bad input (one ``corrview: error: ...`` line on stderr),
130 interrupted.  ``main(argv)`` runs a parser holding only these commands.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.util
import shlex
import sys
import time
import warnings
from pathlib import Path

from tqdm import tqdm

from matcher.io.correspondence_io import FORMATS, format_from_path, write_correspondence

__all__ = ["register", "build_parser", "main"]

PROG = "corrview"
EXIT_OK, EXIT_PAIRS_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


# ----------------------------------------------------------------------------- parser


_DEFERRED_COMMANDS = {
    "train": ("matcher.learning.training", "unsupervised training of the DiffusionNet feature extractor"),
    "evaluate": (
        "matcher.benchmark.evaluation",
        "score the matcher on a benchmark dataset (protocol of docs: mean geodesic error x100, flips)",
    ),
}
"""Sub-commands defined by ``register_cli(subparsers)`` of another module: command -> (module, one-line help)."""


class _DeferredCommandParser(argparse.ArgumentParser):
    """Parser of sub-command `command`, whose options and handler come from ``register_cli`` of
    `module_name`; the module is imported when the command is parsed, not when the parser is built."""

    def __init__(self, command: str, module_name: str, **kwargs):
        super().__init__(**kwargs)
        self.command = command
        self.module_name = module_name

    def parse_known_args(self, args=None, namespace=None):
        commands = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(self.module_name).register_cli(commands)
        command_parser = commands.choices[self.command]
        command_parser.prog = self.prog
        return command_parser.parse_known_args(args, namespace)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``match``, ``batch``, ``info`` (and ``train``/``evaluate`` when available) to ``subparsers``."""
    match_parser = subparsers.add_parser(
        "match",
        help="densely match SOURCE to TARGET and write the point map",
        description="Match every vertex of SOURCE to a vertex of TARGET and write the map "
        "(one 0-based target index per source vertex in .txt/.npy, 1-based in .mat/.map).",
    )
    match_parser.add_argument("source", metavar="SOURCE", help="source mesh file (.off, .obj, .ply, .stl, ...)")
    match_parser.add_argument("target", metavar="TARGET", help="target mesh file")
    match_parser.add_argument("-o", "--output", required=True, metavar="OUT", help="output map file")
    _add_match_options(match_parser)
    match_parser.set_defaults(func=_run_match)

    batch_parser = subparsers.add_parser(
        "batch",
        help="match every pair listed in a PAIRS file",
        description="Each non-empty line of PAIRS not starting with '#' names a source and a target mesh "
        "(relative to the PAIRS file's folder; quote paths with spaces). Writes "
        "OUT_DIR/<source stem>__<target stem>.<format>. Failing pairs are reported and skipped; "
        "existing outputs are skipped unless --force.",
    )
    batch_parser.add_argument("pairs", metavar="PAIRS", help="text file listing one mesh pair per line")
    batch_parser.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder")
    _add_match_options(batch_parser)
    batch_parser.set_defaults(func=_run_batch)

    info_parser = subparsers.add_parser(
        "info",
        help="report on a mesh file (size, defects, whether it can be matched)",
        description="Print what the loader sees in MESH. Exit code 0 if it can be matched, 2 if not.",
    )
    info_parser.add_argument("mesh", metavar="MESH", help="mesh file")
    info_parser.set_defaults(func=_run_info)

    for command, (module_name, summary) in _DEFERRED_COMMANDS.items():
        if importlib.util.find_spec(module_name) is not None:
            placeholder = subparsers.add_parser(command, help=summary)
            subparsers.choices[command] = _DeferredCommandParser(command, module_name, prog=placeholder.prog)


def _integer_at_least(minimum: int):
    """An argparse ``type`` accepting integers >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, not {value}")
        return value

    return parse


def _non_negative_number(text: str) -> float:
    """An argparse ``type`` accepting finite numbers >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (0.0 <= value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, not {text}")
    return value


def _add_match_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format", choices=FORMATS, default=None,
        help="output format (default: from the output extension; txt for batch)",
    )
    add_matcher_options(parser)
    parser.add_argument("--force", action="store_true", help="overwrite existing output files")
    parser.add_argument("--quiet", action="store_true", help="no progress or summary, only warnings and errors")


def add_matcher_options(parser: argparse.ArgumentParser) -> None:
    """The options of the matcher itself (shared by ``match``, ``batch`` and ``evaluate``); read them back with
    :func:`matcher_options`."""
    parser.add_argument("--fast", action="store_true",
                        help="fast preset, ~3x faster: one refinement candidate, no WKS check (so no fusion), one "
                             "all-vertex iteration; a learned map that is not self-consistent (round-trip "
                             "inconsistency above 0.05) is made again with the default settings (README, Speed and "
                             "Accuracy); --feature-weight given beside it wins")
    parser.add_argument("--no-refine", dest="refine", action="store_const", const=False, default=None,
                        help="skip the ZoomOut refinement")
    parser.add_argument("--features", choices=("learned", "descriptors"), default=None,
                        help="learned DiffusionNet features (default) or WKS descriptors")
    parser.add_argument("--recovery", choices=("cq", "c"), default=None,
                        help="point-map recovery: orientation-aware C+Q (default) or C only")
    parser.add_argument("--adapt", type=_integer_at_least(0), default=None, metavar="N",
                        help="test-time adaptation steps of the learned features (default 0)")
    parser.add_argument("--weights", default=None, metavar="PT",
                        help="DiffusionNet weights file to use instead of the bundled one (with its .json and .sha256)")
    parser.add_argument("--k", type=_integer_at_least(2), default=None, metavar="K",
                        help="Laplace-Beltrami eigenpairs per mesh")
    parser.add_argument("--k-init", type=_integer_at_least(2), default=None, metavar="K",
                        help="size of the initial functional map (default: 40 for learned features, 30 for WKS)")
    parser.add_argument("--feature-weight", type=_non_negative_number, default=None, metavar="W",
                        help="weight of the features beside the spectral embedding in ZoomOut's point matching "
                             "(default: 2 for WKS descriptors; learned features try 0 and 2 and keep the more consistent "
                             "maps; 0: the spectral embedding alone)")
    parser.add_argument("--no-wks-check", dest="wks_check", action="store_const", const=False, default=None,
                        help="keep the learned map even when its round-trip inconsistency is high (default: "
                             "such maps are checked against the WKS-descriptor map and the more consistent is kept)")
    parser.add_argument("--no-fuse", dest="fuse", action="store_const", const=False, default=None,
                        help="with the WKS check, keep the most consistent candidate map as it is (default: also fuse "
                             "it vertex by vertex with the other candidates where their round trips are clearly "
                             "shorter, and keep the fused map when it ends more consistent; README, Accuracy)")
    parser.add_argument("--hard-maps", dest="soft_maps", action="store_const", const=False, default=None,
                        help="fit ZoomOut's functional maps to nearest-neighbour point maps only (default: the learned "
                             "candidate with features in its queries fits them to Sinkhorn-balanced soft maps; README, "
                             "Accuracy)")


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser holding only the matcher's sub-commands."""
    parser = argparse.ArgumentParser(prog=PROG, description="Dense 3D shape correspondence.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: sys.argv[1:]) and run the chosen sub-command; returns the exit code."""
    args = build_parser().parse_args(argv)
    return args.func(args)


# ----------------------------------------------------------------------------- helpers


def _error(message: str) -> None:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)


def _warning(message: str) -> None:
    print(f"{PROG}: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _describe(error: BaseException) -> str:
    """One-line description of an exception, e.g. 'cat.off: No such file or directory'."""
    if isinstance(error, OSError) and error.strerror:
        return f"{error.filename}: {error.strerror}" if error.filename else error.strerror
    return str(error) or type(error).__name__


def _reports_errors(handler):
    """Turn bad-input exceptions into one stderr line and exit code 2, Ctrl-C into exit code 130."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        from matcher.progress import MatchCancelled

        try:
            return handler(args)
        except (OSError, ValueError) as error:  # includes MeshError and CorrespondenceFileError
            _error(_describe(error))
            return EXIT_BAD_INPUT
        except (KeyboardInterrupt, MatchCancelled):
            _error("interrupted")
            return EXIT_INTERRUPTED

    return run


def _match_collecting_warnings(source, target, **kwargs):
    """``matcher.pipeline.match`` with the Python warnings it raises gathered instead of printed.

    Returns (Correspondence, warning lines): ``Correspondence.warnings`` plus any other warning, once each.
    """
    from matcher.pipeline import match

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        correspondence = match(source, target, **kwargs)
    messages = list(dict.fromkeys([*correspondence.warnings, *(str(w.message) for w in caught)]))
    return correspondence, messages


def _file_label(mesh) -> str:
    return Path(mesh.path).name if mesh.path else mesh.name


def matcher_options(args: argparse.Namespace) -> dict:
    """The options of :func:`add_matcher_options` given on the command line, as ``matcher.pipeline.match``
    keyword arguments."""
    options = {
        "features": args.features,
        "recovery": args.recovery,
        "refine": args.refine,
        "adapt_steps": args.adapt,
        "k": args.k,
        "k_init": args.k_init,
        "weights": args.weights,
        "wks_check": args.wks_check,
        "fuse": args.fuse,
        "soft_maps": args.soft_maps,
        "feature_weight": args.feature_weight,
        "fast": args.fast or None,
    }
    return {name: value for name, value in options.items() if value is not None}


class _StageProgress:
    """A ``progress(stage, fraction)`` callback on stderr: a tqdm bar on a terminal, else one line per stage."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.interactive = enabled and sys.stderr.isatty()
        self.bar: tqdm | None = None
        self.stage: str | None = None

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        percent = round(100 * min(max(fraction, 0.0), 1.0))
        if self.interactive:
            if self.bar is None:
                self.bar = tqdm(total=100, file=sys.stderr, leave=False,
                                bar_format="{desc:<20} {bar} {percentage:3.0f}% {elapsed}")
            self.bar.set_description_str(stage, refresh=False)
            self.bar.n = percent
            self.bar.refresh()
        elif stage != self.stage:
            print(f"[{percent:3d}%] {stage}", file=sys.stderr, flush=True)
        self.stage = stage

    def __enter__(self) -> "_StageProgress":
        return self

    def __exit__(self, *exc_info) -> None:
        if self.bar is not None:
            self.bar.close()


# ----------------------------------------------------------------------------- match


@_reports_errors
def _run_match(args: argparse.Namespace) -> int:
    output = Path(args.output)
    fmt = args.format or format_from_path(output)
    if output.exists() and not args.force:
        raise ValueError(f"{output}: already exists (use --force to overwrite)")
    if not output.parent.is_dir():
        raise ValueError(f"{output}: output folder {output.parent} does not exist")

    started = time.perf_counter()
    with _StageProgress(not args.quiet) as progress:
        correspondence, messages = _match_collecting_warnings(
            args.source, args.target, progress=progress, **matcher_options(args)
        )
    elapsed = time.perf_counter() - started
    write_correspondence(output, correspondence, fmt=fmt)

    for message in messages:
        _warning(message)
    if not args.quiet:
        source, target = correspondence.source, correspondence.target
        print(
            f"matched {_file_label(source)} ({source.n_input_vertices} vertices) -> "
            f"{_file_label(target)} ({target.n_input_vertices} vertices) in {elapsed:.1f} s with "
            f"{correspondence.describe()}; wrote {output}"
        )
    return EXIT_OK


# ----------------------------------------------------------------------------- batch


def _read_pairs(pairs_path: Path) -> list[tuple[int, Path, Path]]:
    """(line number, source path, target path) for each pair line; ValueError naming every bad line."""
    folder = pairs_path.parent
    pairs, problems = [], []
    for line_number, line in enumerate(pairs_path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            fields = shlex.split(line)
        except ValueError as error:  # unbalanced quotes
            problems.append(f"line {line_number}: {error}")
            continue
        if len(fields) != 2:
            problems.append(f"line {line_number}: expected two mesh paths, found {len(fields)}")
            continue
        source, target = (folder / Path(field).expanduser() for field in fields)
        pairs.append((line_number, source, target))
    if problems:
        raise ValueError(f"{pairs_path}: {'; '.join(problems)}")
    if not pairs:
        raise ValueError(f"{pairs_path}: lists no mesh pairs")
    return pairs


def _output_names(pairs, out_dir: Path, fmt: str, pairs_path: Path) -> list[Path]:
    """OUT_DIR/<source stem>__<target stem>.<fmt> per pair; ValueError when two pairs would share a file."""
    outputs, first_line = [], {}
    for line_number, source, target in pairs:
        output = out_dir / f"{source.stem}__{target.stem}.{fmt}"
        if output in first_line:
            raise ValueError(
                f"{pairs_path}: lines {first_line[output]} and {line_number} would both write {output.name}"
            )
        first_line[output] = line_number
        outputs.append(output)
    return outputs


@_reports_errors
def _run_batch(args: argparse.Namespace) -> int:
    from matcher.geometry.mesh import load_mesh

    pairs_path = Path(args.pairs)
    pairs = _read_pairs(pairs_path)
    fmt = args.format or "txt"
    out_dir = Path(args.output)
    outputs = _output_names(pairs, out_dir, fmt, pairs_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    options = matcher_options(args)

    # Each mesh is loaded once (its operators then come from the disk cache) and dropped after its last pair.
    last_use = {}
    for index, (_, source, target) in enumerate(pairs):
        last_use[source.resolve()] = last_use[target.resolve()] = index
    loaded: dict[Path, object] = {}

    def mesh_for(path: Path):
        key = path.resolve()
        if key not in loaded:
            try:
                loaded[key] = load_mesh(path)
            except Exception as error:  # remembered so that every pair using this mesh reports it
                loaded[key] = error
        if isinstance(loaded[key], Exception):
            raise loaded[key]
        return loaded[key]

    written = skipped = 0
    failures: list[str] = []
    started = time.perf_counter()
    interactive = not args.quiet and sys.stderr.isatty()
    with tqdm(total=len(pairs), file=sys.stderr, unit="pair", disable=not interactive) as bar:
        for index, ((line_number, source, target), output) in enumerate(zip(pairs, outputs)):
            label = f"{source.name} -> {target.name}"
            if interactive:
                bar.set_postfix_str(label)
            elif not args.quiet:
                print(f"[{index + 1}/{len(pairs)}] {label}", file=sys.stderr, flush=True)
            if output.exists() and not args.force:
                skipped += 1
                bar.write(f"{PROG}: skipped {label}: {output} exists (use --force to overwrite)", file=sys.stderr)
            else:
                try:
                    correspondence, messages = _match_collecting_warnings(
                        mesh_for(source), mesh_for(target), **options
                    )
                    write_correspondence(output, correspondence, fmt=fmt)
                    written += 1
                    for message in messages:
                        bar.write(f"{PROG}: warning: {label}: {' '.join(message.split())}", file=sys.stderr)
                except KeyboardInterrupt:
                    raise
                except Exception as error:  # one bad pair must not stop the batch; say what went wrong
                    kind = "" if isinstance(error, (OSError, ValueError)) else f"{type(error).__name__}: "
                    failures.append(label)
                    bar.write(
                        f"{PROG}: error: {pairs_path.name} line {line_number} ({label}): "
                        f"{kind}{' '.join(_describe(error).split())}",
                        file=sys.stderr,
                    )
            for path in {source.resolve(), target.resolve()}:
                if last_use[path] == index:
                    loaded.pop(path, None)
            bar.update(1)

    if not args.quiet:
        print(
            f"batch: {written} written, {skipped} skipped, {len(failures)} failed "
            f"of {len(pairs)} pairs in {time.perf_counter() - started:.1f} s; outputs in {out_dir}"
        )
    return EXIT_PAIRS_FAILED if failures else EXIT_OK


# ----------------------------------------------------------------------------- info


@_reports_errors
def _run_info(args: argparse.Namespace) -> int:
    from matcher.geometry.mesh import inspect_mesh

    report = inspect_mesh(args.mesh)
    print(report.format())
    return EXIT_OK if report.ok else EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
