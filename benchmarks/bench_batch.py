"""Throughput of ``batch`` with 1 and with N worker processes on SMAL_r test pairs, and whether their maps agree.

    .venv/bin/python benchmarks/bench_batch.py [--pairs 20] [--workers 2]

The first ``--pairs`` pairs of the SMAL_r protocol list (pairs of ``shapes_test/``; speed only, nothing is tuned
here) are written to a pairs file and matched twice by ``python main.py batch`` in fresh processes, each with an
empty disk cache of its own (so every run computes every mesh's operators and features): once with ``--workers 1``
and once with ``--workers N``. Prints each run's wall time and pairs per minute, the speed-up (target >= 1.6x with
2 workers on 2 cores) and whether every map file is byte-identical between the runs.
"""
from __future__ import annotations

import argparse
import filecmp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from matcher.benchmark.datasets import get_dataset  # noqa: E402

DATA = Path(os.environ.get("CORRVIEW_DATA", ROOT.parent / "shared" / "data")).resolve()


def run_batch(pairs_file: Path, out_dir: Path, workers: int) -> float:
    """Seconds of one ``batch`` process over ``pairs_file`` with ``workers`` workers and an empty cache."""
    env = dict(os.environ, CORRVIEW_CACHE=tempfile.mkdtemp(prefix="bench_batch_cache_"))
    started = time.perf_counter()
    subprocess.run([sys.executable, str(ROOT / "main.py"), "batch", str(pairs_file), "-o", str(out_dir),
                    "--workers", str(workers), "--quiet"], check=True, env=env)
    return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20, help="SMAL_r test pairs (default 20)")
    parser.add_argument("--workers", type=int, default=2, help="workers of the parallel run (default 2)")
    args = parser.parse_args()
    if args.pairs < 1 or args.workers < 2:
        sys.exit("bench_batch: need --pairs >= 1 and --workers >= 2")
    dataset = get_dataset("SMAL_r")
    if not dataset.folder(DATA).is_dir():
        sys.exit(f"bench_batch: no SMAL_r data under {DATA} (set CORRVIEW_DATA)")
    folder = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    pairs = dataset.test_pairs(DATA)[: args.pairs]
    pairs_file = folder / "pairs.txt"
    pairs_file.write_text("".join(f"{dataset.shape_path(DATA, a)} {dataset.shape_path(DATA, b)}\n" for a, b in pairs))
    load = os.getloadavg()
    print(f"{len(pairs)} SMAL_r pairs, {os.cpu_count()} cores, load average {load[0]:.1f} before the runs")
    seconds = {}
    for workers in (1, args.workers):
        seconds[workers] = run_batch(pairs_file, folder / f"workers{workers}", workers)
        print(f"--workers {workers}: {seconds[workers]:7.1f} s, {60 * len(pairs) / seconds[workers]:5.2f} pairs/min",
              flush=True)
    speedup = seconds[1] / seconds[args.workers]
    print(f"speed-up with {args.workers} workers: {speedup:.2f}x   target >= 1.6x with 2 workers on 2 cores")
    maps = sorted(path.name for path in (folder / "workers1").iterdir() if path.name != "summary.csv")
    identical = all(filecmp.cmp(folder / "workers1" / name, folder / f"workers{args.workers}" / name, shallow=False)
                    for name in maps)
    print(f"{len(maps)} maps, {'all byte-identical' if identical else 'NOT identical'} between the runs")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
