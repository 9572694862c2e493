"""The ``match``, ``batch`` and ``info`` sub-commands.

Their handlers import the matcher (and so torch) only when they run.
"""

from __future__ import annotations

import argparse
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
    integer_at_least,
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
        help="match every pair of a PAIRS file, of the meshes of a folder, or of a folder to a template",
        description="The pairs: each non-empty line of PAIRS not starting with '#' names a source and a target mesh "
        "and, optionally, a third column: a landmark file for that pair (the format of match --landmarks); "
        "all paths relative to the PAIRS file's folder; quote paths with spaces. Or --all-pairs DIR: every ordered "
        "pair of the meshes (.off .obj .ply .stl) in DIR; or --to TEMPLATE DIR: every mesh of DIR to TEMPLATE. "
        "Writes OUT_DIR/<source stem>__<target stem>.<format> and OUT_DIR/summary.csv (a row per pair as it "
        "finishes: vertices, seconds, round-trip inconsistency, orientation agreement, confidence verdict, "
        "candidate kept, warnings). Pairs run in --workers processes, or on a Dask cluster with --scheduler. "
        "Failing pairs are reported and skipped; existing outputs are skipped unless --force, so a stopped batch "
        "resumes. A landmark file that is missing or unreadable stops the batch before any match (exit 2); one "
        "whose ids do not fit its meshes fails that pair.",
    )
    batch_parser.add_argument("pairs", metavar="PAIRS|DIR", nargs="?", default=None,
                              help="text file listing one mesh pair per line (with --to: the folder of meshes)")
    batch_parser.add_argument("-o", "--output", required=True, metavar="OUT_DIR", help="output folder")
    batch_parser.add_argument("--all-pairs", metavar="DIR", default=None,
                              help="match every ordered pair of the meshes in DIR instead of a PAIRS file")
    batch_parser.add_argument("--to", metavar="TEMPLATE", default=None,
                              help="match every mesh of DIR (the positional argument) to TEMPLATE")
    batch_parser.add_argument(
        "--workers", type=integer_at_least(1), default=None, metavar="N",
        help="pairs matched at once in worker processes, each with its share of the cores' threads (default: the "
        "number of cores; 1: one after the other in this process; with --scheduler local: the cluster's workers, "
        "default 2)")
    batch_parser.add_argument(
        "--scheduler", metavar="ADDRESS", default=None,
        help="run the pairs on the Dask distributed cluster at ADDRESS (e.g. tcp://HOST:8786), one task per pair, "
        "the files written here; 'local': an embedded 2-worker cluster on 127.0.0.1")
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


def _batch_pairs(args: argparse.Namespace) -> list:
    """The pairs of ``batch``: from PAIRS, ``--all-pairs DIR`` or ``--to TEMPLATE DIR`` (exactly one of them)."""
    from matcher.cli import batch

    given = [name for name, value in (("PAIRS", args.pairs and not args.to), ("--all-pairs", args.all_pairs),
                                      ("--to", args.to)) if value]
    if len(given) > 1:
        raise ValueError(f"batch: {' and '.join(given)} cannot be combined (give a PAIRS file, --all-pairs DIR or "
                         "--to TEMPLATE DIR)")
    if args.all_pairs:
        return batch.all_pairs(Path(args.all_pairs))
    if args.to:
        if not args.pairs:
            raise ValueError("batch: --to TEMPLATE needs the folder of meshes to match to it (--to TEMPLATE DIR)")
        return batch.pairs_to_template(Path(args.to), Path(args.pairs))
    if not args.pairs:
        raise ValueError("batch: give a PAIRS file, --all-pairs DIR or --to TEMPLATE DIR")
    return batch.read_pairs_file(Path(args.pairs))


def _output_names(pairs, out_dir: Path, fmt: str) -> list[Path]:
    """OUT_DIR/<source stem>__<target stem>.<fmt> per pair; ValueError when two pairs would share a file."""
    outputs, first = [], {}
    for spec in pairs:
        output = out_dir / f"{spec.source.stem}__{spec.target.stem}.{fmt}"
        if output in first:
            raise ValueError(f"{first[output].origin} ({first[output].label}) and {spec.origin} ({spec.label}) "
                             f"would both write {output.name}")
        first[output] = spec
        outputs.append(output)
    return outputs


@reports_errors
def _run_batch(args: argparse.Namespace) -> int:
    from matcher.cli import batch

    pairs = _batch_pairs(args)
    fmt = args.format or "txt"
    out_dir = Path(args.output)
    outputs = _output_names(pairs, out_dir, fmt)
    if args.scheduler not in (None, "local") and args.workers is not None:
        raise ValueError("batch: --workers does not apply with --scheduler ADDRESS (the cluster's workers run the "
                         "pairs)")
    out_dir.mkdir(parents=True, exist_ok=True)
    options = matcher_options(args)

    todo, skipped = [], 0
    for index, (spec, output) in enumerate(zip(pairs, outputs)):
        if output.exists() and not args.force:
            skipped += 1
            print(f"{PROG}: skipped {spec.label}: {output} exists (use --force to overwrite)", file=sys.stderr)
        else:
            todo.append(index)
    workers = args.workers if args.workers is not None else batch.available_cores()
    parallel = args.scheduler is not None or min(workers, len(todo)) > 1
    tasks = [batch.PairTask(index, str(pairs[index].source), str(pairs[index].target),
                            None if pairs[index].landmarks is None else str(pairs[index].landmarks), options,
                            side_process=not parallel)
             for index in todo]

    written = 0
    failures: list[str] = []
    unreliable: list[str] = []  # pairs whose maps the confidence verdict calls probably wrong in places
    started = time.perf_counter()
    interactive = not args.quiet and sys.stderr.isatty()
    client = cluster = results = summary = None
    try:
        if args.scheduler is not None and tasks:
            client, cluster = batch.connect(args.scheduler, args.workers or 2)
        summary = batch.Summary(out_dir, {outputs[index].name for index in todo})
        if client is not None:
            if not args.quiet:
                print(f"batch: {len(tasks)} pairs on the Dask cluster at {client.scheduler.address}", file=sys.stderr)
            results = batch.run_on_cluster(tasks, client)
        elif parallel and args.scheduler is None:
            results = batch.run_in_processes(tasks, min(workers, len(tasks)))
        else:
            results = batch.run_here(tasks)
        with tqdm(total=len(tasks), file=sys.stderr, unit="pair", disable=not interactive) as bar:
            for done, result in enumerate(results, start=1):
                spec, output = pairs[result.index], outputs[result.index]
                if result.error is None:
                    try:
                        write_correspondence(output, result.source_to_target, fmt=fmt, source=result.source,
                                             target=result.target, C=result.C, Q=result.Q, landmarks=result.landmarks)
                    except (OSError, ValueError) as error:
                        result.error = describe(error)
                summary.add(spec, output, result)
                if result.error is None:
                    written += 1
                    if result.reliable is False:
                        unreliable.append(spec.label)
                    for message in result.messages:
                        bar.write(f"{PROG}: warning: {spec.label}: {one_line(message)}", file=sys.stderr)
                    if not args.quiet and not interactive:
                        print(f"[{done}/{len(tasks)}] {spec.label}: {result.seconds:.1f} s", file=sys.stderr,
                              flush=True)
                else:  # one bad pair must not stop the batch; say what went wrong
                    failures.append(spec.label)
                    bar.write(f"{PROG}: error: {spec.origin} ({spec.label}): {result.error}", file=sys.stderr)
                if interactive:
                    bar.set_postfix_str(spec.label)
                bar.update(1)
    finally:  # on Ctrl-C too: pending pairs cancelled, workers and cluster stopped, the summary closed
        if results is not None:
            results.close()
        if summary is not None:
            summary.close()
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()

    if not args.quiet:
        where = (f"on the Dask cluster {args.scheduler}" if args.scheduler is not None
                 else f"in {min(workers, len(tasks))} worker processes" if parallel else "in this process")
        print(
            f"batch: {written} written, {skipped} skipped, {len(failures)} failed "
            f"of {len(pairs)} pairs in {time.perf_counter() - started:.1f} s {where}; outputs and "
            f"{batch.SUMMARY_NAME} in {out_dir}"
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

