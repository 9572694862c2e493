"""The default matcher (or other options, other weights) on the out-of-class proxies of
:mod:`matcher.benchmark.proxies`, made from the training splits only.

    .venv/bin/python benchmarks/eval_proxies.py [--sets A,B,...] [--count N] [--seed S] [--weights P] [--fast]
        [--out maps.csv]

Prints one line per pair (error x100, the protocol of ../shared/data/README.md on the proxies' ground-truth points;
the mirrored ground truth's error where it is known; the confidence verdict) and per set the mean error, the
flipped pairs (error against the mirrored ground truth below the direct one) and the maps judged unreliable.
``--weights`` scores another weights file (e.g. a fine-tune, or ``train`` with ``exclude_shapes: ["hippo"]`` on
``SMAL_r_train_hippos_left_out``). The default sets are the ones of docs/benchmarks.md (Out-of-class proxies).
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from matcher.benchmark import proxies  # noqa: E402

DATA = Path(os.environ.get("CORRVIEW_DATA", ROOT.parent / "shared" / "data"))
DEFAULT_SETS = ("human_animal", "FAUST_r_train_stretched", "SMAL_r_train_stretched", "FAUST_r_train_mirrored",
                "SMAL_r_train_hippos_left_out")


def summary_line(set_name: str, rows: list[dict]) -> str:
    """Mean error, flipped and unreliable counts of one set's rows."""
    known = [row for row in rows if row["flipped"] is not None]
    flipped = f"{sum(row['flipped'] for row in known)}/{len(known)}" if known else "n/a"
    unreliable = sum(not row["reliable"] for row in rows)
    return (f"{set_name:30s} {len(rows):3d} pairs  mean error {np.mean([row['error'] for row in rows]):6.2f}  "
            f"flipped {flipped}  unreliable {unreliable}/{len(rows)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default=",".join(DEFAULT_SETS),
                        help=f"comma-separated proxy sets (known: {', '.join(proxies.PROXY_SETS)})")
    parser.add_argument("--count", type=int, default=10, help="pairs per set (default 10)")
    parser.add_argument("--seed", type=int, default=proxies.SEED, help=f"pairs' seed (default {proxies.SEED})")
    parser.add_argument("--weights", help="a weights file (.pt) instead of the bundled one")
    parser.add_argument("--fast", action="store_true", help="the fast preset")
    parser.add_argument("--out", type=Path, help="write one CSV row per map here (rewritten after every pair)")
    args = parser.parse_args()
    sets = [name.strip() for name in args.sets.split(",") if name.strip()]
    unknown = [name for name in sets if name not in proxies.PROXY_SETS]
    if unknown or not sets:
        sys.exit(f"eval_proxies: unknown proxy set(s) {unknown} (known: {', '.join(proxies.PROXY_SETS)})")
    if args.count < 1:
        sys.exit("eval_proxies: --count must be >= 1")
    if not DATA.is_dir():
        sys.exit(f"eval_proxies: no benchmark data at {DATA} (set CORRVIEW_DATA)")
    options = {"fast": True} if args.fast else {}
    if args.weights:
        options["weights"] = args.weights
    rows, by_set = [], {}
    for set_name in sets:
        for row in proxies.scored_maps(set_name, DATA, args.count, seed=args.seed, **options):
            rows.append(row)
            by_set.setdefault(set_name, []).append(row)
            mirrored = "" if row["mirrored_error"] is None else f"  mirrored {row['mirrored_error']:6.2f}"
            print(f"{set_name:30s} {row['pair']:52s} error {row['error']:6.2f}{mirrored}  "
                  f"{'reliable' if row['reliable'] else 'UNRELIABLE'}  kept {row['kept']}  {row['seconds']:.1f} s",
                  flush=True)
            if args.out:
                with open(args.out, "w", newline="") as stream:
                    writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
                    writer.writeheader()
                    writer.writerows(rows)
    for set_name, set_rows in by_set.items():
        print(summary_line(set_name, set_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
