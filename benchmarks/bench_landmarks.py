"""Speed of a rematch with landmarks on a warm 5k pair: what the viewer's "rematch with landmarks" costs.

    .venv/bin/python benchmarks/bench_landmarks.py [--repeats N] [--landmarks 1,3,5,10] [--fast] [--profile N]

The bundled sample pair resources/samples/creature_a.off (5000 vertices) -> creature_b.off (4800) is matched once
to warm the caches (operators and learned features come from a fresh cache directory), then, in the same process,
``--repeats`` times (default 3) without landmarks and with each number of landmarks of ``--landmarks`` (pairs of
the bundled ground truth creature_a.vts / creature_b.vts, spread by farthest-point sampling, seed 0). Prints the
median wall time of each, its median CPU time (process time: what a busy machine disturbs least; the match runs
BLAS on one thread, the operators' two threads are cached) and the per-stage times of its last run. ``--fast``: the
fast preset as well. ``--profile N``: one more run of each preset with the largest landmark count under cProfile
(process time), and its N functions with the most cumulative time.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "resources" / "samples"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--landmarks", default="1,3,5,10", help="comma-separated landmark counts")
    parser.add_argument("--fast", action="store_true", help="also time the fast preset")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="profile one run with the most landmarks per preset; print its N costliest functions")
    args = parser.parse_args(argv)
    counts = [int(text) for text in args.landmarks.split(",") if text.strip()]
    with tempfile.TemporaryDirectory() as cache:
        os.environ["CORRVIEW_CACHE"] = cache
        sys.path.insert(0, str(ROOT))
        import numpy as np

        from matcher import load_mesh, match
        from matcher.io.correspondence_io import read_vts
        from matcher.spectral.landmarks import farthest_point_landmarks

        source, target = load_mesh(SAMPLES / "creature_a.off"), load_mesh(SAMPLES / "creature_b.off")
        truth = np.stack([read_vts(SAMPLES / "creature_a.vts"), read_vts(SAMPLES / "creature_b.vts")], axis=1)
        started = time.perf_counter()
        first = match(source, target)
        print(f"first (cold) match: {time.perf_counter() - started:.2f} s ({first.feature_source} features)")
        presets = [("default", {})] + ([("fast", {"fast": True})] if args.fast else [])
        for preset, options in presets:
            for count in [0, *counts]:
                landmarks = farthest_point_landmarks(source.input_vertices, truth, count, seed=0) if count else None
                times, cpu_times, result = [], [], None
                for _ in range(args.repeats):
                    started, cpu_started = time.perf_counter(), time.process_time()
                    result = match(source, target, landmarks=landmarks, **options)
                    times.append(time.perf_counter() - started)
                    cpu_times.append(time.process_time() - cpu_started)
                stages = ", ".join(f"{name} {seconds:.2f}" for name, seconds in result.timings.items()
                                   if name not in ("total", "load"))
                print(f"{preset:8s} {count:2d} landmarks: median {statistics.median(times):.2f} s over "
                      f"{args.repeats}, CPU {statistics.median(cpu_times):.2f} s (kept {result.trace.kept}; {stages})",
                      flush=True)
            if args.profile and counts:
                import cProfile
                import pstats

                landmarks = farthest_point_landmarks(source.input_vertices, truth, max(counts), seed=0)
                profiler = cProfile.Profile(time.process_time)
                profiler.runcall(match, source, target, landmarks=landmarks, **options)
                print(f"{preset}: profile of one match with {max(counts)} landmarks")
                pstats.Stats(profiler, stream=sys.stdout).sort_stats("cumulative").print_stats(args.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
