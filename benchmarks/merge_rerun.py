"""An earlier full-set evaluation with some of its pairs evaluated again: the merged per-pair table and its summary.

    .venv/bin/python benchmarks/merge_rerun.py EARLIER/per_pair.csv RERUN/per_pair.csv [--out merged.csv]

For a change that can only alter some maps (e.g. only maps judged unreliable, whose reliable maps
``benchmarks/check_maps_unchanged.py`` shows bit-identical), re-run just those pairs
(``evaluate --only EARLIER/per_pair.csv --only-unreliable --out RERUN``) and merge: every row of RERUN replaces the
row of the same pair in EARLIER. Prints the merged mean and median error x100, the flipped pairs, the maps judged
unreliable and how many rows were replaced, with the mean of the replaced rows before and after.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np


def read_rows(path: Path) -> list[dict]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("earlier", type=Path, help="per_pair.csv of the full-set run")
    parser.add_argument("rerun", type=Path, help="per_pair.csv of the pairs evaluated again")
    parser.add_argument("--out", type=Path, help="write the merged per_pair.csv here")
    args = parser.parse_args(argv)
    earlier, rerun = read_rows(args.earlier), read_rows(args.rerun)
    replaced = {(row["source"], row["target"]): row for row in rerun}
    names = {(row["source"], row["target"]) for row in earlier}
    missing = sorted(set(replaced) - names)
    if missing:
        sys.exit(f"merge_rerun: {len(missing)} re-run pairs are not in {args.earlier} (first: {missing[0]})")
    merged = [replaced.get((row["source"], row["target"]), row) for row in earlier]
    errors = np.array([float(row["error_x100"]) for row in merged])
    flipped = [row for row in merged if row.get("flipped") not in (None, "")]
    unreliable = sum(row.get("reliable") == "0" for row in merged)
    before = [float(row["error_x100"]) for row in earlier if (row["source"], row["target"]) in replaced]
    after = [float(replaced[(row["source"], row["target"])]["error_x100"]) for row in earlier
             if (row["source"], row["target"]) in replaced]
    print(f"{len(merged)} pairs, {len(replaced)} replaced (their mean {np.mean(before):.2f} -> {np.mean(after):.2f})")
    print(f"mean error x100 {errors.mean():.2f}, median {np.median(errors):.2f}, flipped "
          f"{sum(row['flipped'] == '1' for row in flipped) if flipped else 'n/a'}, unreliable {unreliable}")
    if args.out:
        with args.out.open("w", newline="") as handle:
            # the columns of both runs (a re-run by a newer version may write more), missing cells left empty
            columns = list(dict.fromkeys([*earlier[0], *rerun[0]]))
            writer = csv.DictWriter(handle, fieldnames=columns, restval="")
            writer.writeheader()
            writer.writerows(merged)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
