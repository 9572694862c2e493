"""The ``match``, ``batch`` and ``info`` sub-commands.

Their handlers import the matcher (and so torch) only when they run.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
import warnings
from pathlib import Path

from tqdm import tqdm

from matcher.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    EXIT_PAIRS_FAILED,
    PROG,
    describe,
    one_line,
    reports_errors,
    warning,
)
from matcher.cli.options import add_matcher_options, matcher_options
from matcher.io.correspondence_io import FORMATS, format_from_path, write_correspondence

__all__ = ["register", "match_collecting_warnings"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``match``, ``batch`` and ``info`` to ``subparsers``."""
    match_parser = subparsers.add_parser(
        "match",
        help="densely match SOURCE to TARGET and write the point map",
        description="Match every vertex of SOURCE to a vertex of TARGET and write the map "
        "(one 0-based target index per source vertex in .txt/.npy, 1-based in .mat/.map).",
    )
    match_parser.add_argument("source", metavar="SOURCE", help="source mesh file (.off, .obj, .ply, .stl, ...)")
    match_parser.add_argument("target", metavar="TARGET", help="target mesh file")
    match_parser.add_argument("-o", "--output", required=True, metavar="OUT", help="output map file")
    match_parser.add_argument(
        "--landmarks", metavar="FILE", default=None,
        help="landmark pairs that steer the match: a text file of 'source_vertex target_vertex' lines (0-based "
        "vertex ids of the two mesh files; '#' comments), or the viewer's landmark .txt/.csv export. A bad file "
        "is an error (exit 2) and nothing is written; the map's header then says '# landmarks: N'")
    _add_match_options(match_parser)
    match_parser.set_defaults(func=_run_match)

    batch_parser = subparsers.add_parser(
        "batch",
        help="match every pair listed in a PAIRS file",
        description="Each non-empty line of PAIRS not starting with '#' names a source and a target mesh "
        "and, optionally, a third column: a landmark file for that pair (the format of match --landmarks); "
        "all paths relative to the PAIRS file's folder; quote paths with spaces. Writes "
        "OUT_DIR/<source stem>__<target stem>.<format>. Failing pairs are reported and skipped; "
        "existing outputs are skipped unless --force. A landmark file that is missing or unreadable stops the "
        "batch before any match (exit 2); one whose ids do not fit its meshes fails that pair.",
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


def _add_match_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format", choices=FORMATS, default=None,
        help="output format (default: from the output extension; txt for batch)",
    )
    add_matcher_options(parser)
    parser.add_argument("--force", action="store_true", help="overwrite existing output files")
    parser.add_argument("--quiet", action="store_true", help="no progress or summary, only warnings and errors")


def match_collecting_warnings(source, target, **kwargs):
    """``matcher.match`` with the Python warnings it raises gathered instead of printed.

    Returns (Correspondence, warning lines): ``Correspondence.warnings`` plus any other warning, once each.
    """
    from matcher import match

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        correspondence = match(source, target, **kwargs)
    messages = list(dict.fromkeys([*correspondence.warnings, *(str(w.message) for w in caught)]))
    return correspondence, messages


def _file_label(mesh) -> str:
    return Path(mesh.path).name if mesh.path else mesh.name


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


@reports_errors
def _run_match(args: argparse.Namespace) -> int:
    output = Path(args.output)
    fmt = args.format or format_from_path(output)
    if output.exists() and not args.force:
        raise ValueError(f"{output}: already exists (use --force to overwrite)")
    if not output.parent.is_dir():
        raise ValueError(f"{output}: output folder {output.parent} does not exist")

    started = time.perf_counter()
    source, target, landmarks = args.source, args.target, None
    if args.landmarks is not None:
        source, target, landmarks = _with_landmarks(source, target, Path(args.landmarks))
    with _StageProgress(not args.quiet) as progress:
        correspondence, messages = match_collecting_warnings(
            source, target, progress=progress, landmarks=landmarks, **matcher_options(args)
        )
    elapsed = time.perf_counter() - started
    write_correspondence(output, correspondence, fmt=fmt, landmarks=len(correspondence.landmarks))

    for message in messages:
        warning(message)
    if not args.quiet:
        source, target = correspondence.source, correspondence.target
        print(
            f"matched {_file_label(source)} ({source.n_input_vertices} vertices) -> "
            f"{_file_label(target)} ({target.n_input_vertices} vertices) in {elapsed:.1f} s with "
            f"{correspondence.describe()}; wrote {output}"
        )
    return EXIT_OK


def _with_landmarks(source, target, landmark_file: Path):
    """(source Mesh, target Mesh, landmark pairs (L, 2)) of mesh files and a landmark file, read and checked
    before any matching (MeshError / LandmarkFileError, both ValueErrors with one-line messages)."""
    from matcher import load_mesh
    from matcher.io.landmarks import read_landmarks

    source_mesh = source if not isinstance(source, (str, Path)) else load_mesh(Path(source))
    target_mesh = target if not isinstance(target, (str, Path)) else load_mesh(Path(target))
    pairs = read_landmarks(landmark_file, source_mesh.n_input_vertices, target_mesh.n_input_vertices)
    return source_mesh, target_mesh, pairs


# ----------------------------------------------------------------------------- batch


def _read_pairs(pairs_path: Path) -> list[tuple[int, Path, Path, Path | None]]:
    """(line number, source path, target path, landmark file or None) for each pair line; ValueError naming every
    bad line (also a landmark file that does not exist or whose lines cannot be read)."""
    from matcher.io.landmarks import LandmarkError, read_landmarks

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
        if len(fields) not in (2, 3):
            problems.append(f"line {line_number}: expected two mesh paths, found {len(fields)} (a third column may "
                            "name the pair's landmark file)")
            continue
        source, target, *landmarks = (folder / Path(field).expanduser() for field in fields)
        landmark_file = landmarks[0] if landmarks else None
        if landmark_file is not None:
            try:  # the file's syntax now, its ids against the meshes when the pair is matched
                read_landmarks(landmark_file, _UNCHECKED, _UNCHECKED)
            except LandmarkError as error:
                problems.append(f"line {line_number}: {error}")
                continue
        pairs.append((line_number, source, target, landmark_file))
    if problems:
        raise ValueError(f"{pairs_path}: {'; '.join(problems)}")
    if not pairs:
        raise ValueError(f"{pairs_path}: lists no mesh pairs")
    return pairs


_UNCHECKED = 2**62  # vertex counts that let read_landmarks check a file's syntax before its meshes are loaded


def _output_names(pairs, out_dir: Path, fmt: str, pairs_path: Path) -> list[Path]:
    """OUT_DIR/<source stem>__<target stem>.<fmt> per pair; ValueError when two pairs would share a file."""
    outputs, first_line = [], {}
    for line_number, source, target, _ in pairs:
        output = out_dir / f"{source.stem}__{target.stem}.{fmt}"
        if output in first_line:
            raise ValueError(
                f"{pairs_path}: lines {first_line[output]} and {line_number} would both write {output.name}"
            )
        first_line[output] = line_number
        outputs.append(output)
    return outputs


@reports_errors
def _run_batch(args: argparse.Namespace) -> int:
    from matcher import load_mesh

    pairs_path = Path(args.pairs)
    pairs = _read_pairs(pairs_path)
    fmt = args.format or "txt"
    out_dir = Path(args.output)
    outputs = _output_names(pairs, out_dir, fmt, pairs_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    options = matcher_options(args)

    # Each mesh is loaded once (its operators then come from the disk cache) and dropped after its last pair.
    last_use = {}
    for index, (_, source, target, _) in enumerate(pairs):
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
    unreliable: list[str] = []  # pairs whose maps the confidence verdict calls probably wrong in places
    started = time.perf_counter()
    interactive = not args.quiet and sys.stderr.isatty()
    with tqdm(total=len(pairs), file=sys.stderr, unit="pair", disable=not interactive) as bar:
        for index, ((line_number, source, target, landmark_file), output) in enumerate(zip(pairs, outputs)):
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
                    source_mesh, target_mesh, landmarks = mesh_for(source), mesh_for(target), None
                    if landmark_file is not None:
                        source_mesh, target_mesh, landmarks = _with_landmarks(source_mesh, target_mesh, landmark_file)
                    correspondence, messages = match_collecting_warnings(
                        source_mesh, target_mesh, landmarks=landmarks, **options
                    )
                    write_correspondence(output, correspondence, fmt=fmt, landmarks=len(correspondence.landmarks))
                    written += 1
                    if correspondence.confidence is not None and not correspondence.confidence.reliable:
                        unreliable.append(label)
                    for message in messages:
                        bar.write(f"{PROG}: warning: {label}: {one_line(message)}", file=sys.stderr)
                except KeyboardInterrupt:
                    raise
                except Exception as error:  # one bad pair must not stop the batch; say what went wrong
                    kind = "" if isinstance(error, (OSError, ValueError)) else f"{type(error).__name__}: "
                    failures.append(label)
                    bar.write(
                        f"{PROG}: error: {pairs_path.name} line {line_number} ({label}): "
                        f"{kind}{describe(error)}",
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
    if unreliable:  # said even with --quiet: these maps need a look
        print(f"batch: {len(unreliable)} map(s) probably wrong in places (place landmarks and rematch): "
              + ", ".join(unreliable))
    return EXIT_PAIRS_FAILED if failures else EXIT_OK


# ----------------------------------------------------------------------------- info


@reports_errors
def _run_info(args: argparse.Namespace) -> int:
    from matcher.geometry.mesh import inspect_mesh

    report = inspect_mesh(args.mesh)
    print(report.format())
    return EXIT_OK if report.ok else EXIT_BAD_INPUT

