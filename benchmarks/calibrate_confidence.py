"""How well the confidence verdict (:mod:`matcher.spectral.confidence`) separates good maps from bad ones.

    .venv/bin/python benchmarks/calibrate_confidence.py [--seed S] [--count N] [--out maps.csv] [--fit]

Calibration maps, all from the training splits of the benchmark data (:mod:`matcher.benchmark.proxies`): the default
matcher's maps of plain FAUST_r and SMAL_r training pairs, the FAUST_r ones composed with the target's left-right
symmetry (mirrored maps: what a symmetry flip returns), maps onto training shapes with 30 % of their surface cut
away, onto stretched (non-isometrically deformed) shapes, and between humans and animals. A map is *bad* when its
mean error (x100, the protocol of ../shared/data/README.md, on the proxies' ground-truth points) is above
``BAD_ABOVE``. Printed: per set the criteria's ranges, then the fraction of bad maps flagged unreliable and of good
maps flagged, for the shipped limits (``Tuning.confidence_*``); ``--fit`` also runs the grid search the shipped
limits were chosen by (the most bad maps flagged with at most 10 % of the good ones flagged).

``--seed`` 20261222 (the default, ``proxies.SEED``) builds the pairs the shipped limits were fitted on; any other seed
draws other pairs, deformations and cuts: a held-out check of the same limits. ``--out`` writes one CSV row per map.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from matcher import match  # noqa: E402
from matcher.benchmark import proxies  # noqa: E402
from matcher.pipeline.candidates import Pair  # noqa: E402
from matcher.pipeline.operators import operators_for  # noqa: E402
from matcher.pipeline.tuning import TUNING  # noqa: E402
from matcher.spectral import confidence  # noqa: E402

DATA = Path(os.environ.get("CORRVIEW_DATA", ROOT.parent / "shared" / "data"))
BAD_ABOVE = 10.0
MAP_SETS = ("FAUST_r_train_plain", "SMAL_r_train_plain", "FAUST_r_train_partial", "FAUST_r_train_stretched",
            "SMAL_r_train_stretched", "human_animal")
MIRRORED = "FAUST_r maps mirrored"
GRID = dict(inconsistency=(0.06, 0.08, 0.10, 0.12, 0.15), orientation=(0.5, 0.7, 0.8, 0.9, 0.95),
            coverage=(0.75, 0.8, 0.85, 0.9), tear=(1.0, 1.5, 2.0, 2.5, 3.0, float("inf")))
CRITERIA = ("inconsistency", "orientation", "coverage", "tear")


def calibration_maps(seed: int, count: int):
    """Yield one dict per calibration map: set, pair, error (x100), inconsistency, orientation, coverage, tear."""
    for set_name in MAP_SETS:
        for pair in proxies.proxy_pairs(set_name, DATA, count, seed=seed):
            started = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = match(pair.source, pair.target)
            error, _ = proxies.pair_errors(result.source_to_target, pair)
            yield dict(set=set_name, pair=pair.name, error=100 * error, inconsistency=result.inconsistency,
                       orientation=result.orientation, coverage=result.confidence.coverage,
                       tear=result.confidence.tear, seconds=time.perf_counter() - started)
            symmetry = proxies.target_symmetry(pair, DATA)
            if symmetry is not None:
                yield _mirrored_map(result, pair, symmetry)


def _mirrored_map(result, pair, symmetry: np.ndarray) -> dict:
    """The criteria and error of ``result``'s maps composed with the target's symmetry (n_T,) (user ids): the map
    a left-right flip returns. The meshes are clean, so the internal numbering is the user's (checked)."""
    source, target = result.source, result.target
    if source.n_vertices != source.n_input_vertices or target.n_vertices != target.n_input_vertices:
        raise ValueError(f"{pair.name}: repaired meshes; the mirrored map needs the user's numbering inside")
    p2p_ST = symmetry[result.source_to_target]          # S -> T, then T's mirror
    p2p_TS = result.target_to_source[symmetry]          # T -> its mirror -> S
    internal = Pair.of(source, operators_for(source), target, operators_for(target))
    verdict = confidence.assess_maps(
        p2p_ST, p2p_TS, vertices_source=source.vertices, faces_source=source.faces, vertices_target=target.vertices,
        faces_target=target.faces, areas_source=internal.ops_source.mass, areas_target=internal.ops_target.mass,
        inconsistency=internal.score(p2p_ST, p2p_TS), orientation=internal.orientation(p2p_TS))
    error, _ = proxies.pair_errors(p2p_ST, pair)
    return dict(set=MIRRORED, pair=pair.name, error=100 * error, inconsistency=verdict.inconsistency,
                orientation=verdict.orientation, coverage=verdict.coverage, tear=verdict.tear, seconds=0.0)


def _unreliable(row: dict, limits: confidence.ConfidenceLimits) -> bool:
    """Whether the verdict under ``limits`` calls the map of ``row`` unreliable."""
    return not confidence.assess(*(row[key] for key in CRITERIA), limits).reliable


def flagged(rows: list[dict], limits: confidence.ConfidenceLimits) -> tuple[int, int, int, int]:
    """(bad maps flagged, bad maps, good maps flagged, good maps) under ``limits``."""
    unreliable = [_unreliable(r, limits) for r in rows]
    bad = [r["error"] > BAD_ABOVE for r in rows]
    return (sum(u and b for u, b in zip(unreliable, bad)), sum(bad),
            sum(u and not b for u, b in zip(unreliable, bad)), len(rows) - sum(bad))


def report(rows: list[dict], fit: bool) -> None:
    print(f"{'set':26s} {'maps':>4s} {'bad':>4s} {'inconsistency':>15s} {'orientation':>15s} {'coverage':>11s} "
          f"{'tear':>11s}")
    for set_name in dict.fromkeys(r["set"] for r in rows):
        mine = [r for r in rows if r["set"] == set_name]
        spans = [f"{min(r[key] for r in mine):.3f}-{max(r[key] for r in mine):.3f}"
                 for key in CRITERIA]
        print(f"{set_name:26s} {len(mine):4d} {sum(r['error'] > BAD_ABOVE for r in mine):4d} "
              f"{spans[0]:>15s} {spans[1]:>15s} {spans[2]:>11s} {spans[3]:>11s}")
    shipped = confidence.ConfidenceLimits(TUNING.confidence_max_inconsistency, TUNING.confidence_min_orientation,
                                          TUNING.confidence_min_coverage, TUNING.confidence_max_tear)
    hit, bad, false, good = flagged(rows, shipped)
    print(f"shipped limits {shipped.inconsistency} / {shipped.orientation} / {shipped.coverage} / {shipped.tear}: "
          f"bad maps flagged "
          f"{hit}/{bad} ({hit / max(bad, 1):.0%}), good maps flagged {false}/{good} ({false / max(good, 1):.0%})")
    for r in rows:
        if r["error"] <= BAD_ABOVE or _unreliable(r, shipped):
            continue
        print(f"  missed: {r['set']} {r['pair']} error {r['error']:.1f}")
    if fit:
        best = max((flagged(rows, confidence.ConfidenceLimits(*values)) + (values,)
                    for values in itertools.product(*GRID.values())),
                   key=lambda f: (f[2] <= 0.1 * f[3], f[0], -f[2]))
        print(f"grid search: {best[4]} flags bad {best[0]}/{best[1]}, good {best[2]}/{best[3]}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=proxies.SEED,
                        help=f"proxy pairs' seed ({proxies.SEED}: the pairs the limits were fitted on)")
    parser.add_argument("--count", type=int, default=10, help="pairs per proxy set (default 10)")
    parser.add_argument("--out", type=Path, help="write one CSV row per map here")
    parser.add_argument("--fit", action="store_true", help="also run the grid search of the limits")
    args = parser.parse_args()
    if not DATA.is_dir():
        sys.exit(f"calibrate_confidence: no benchmark data at {DATA} (set CORRVIEW_DATA)")
    rows = []
    for row in calibration_maps(args.seed, args.count):
        rows.append(row)
        print(f"{row['set']:26s} {row['pair']:48s} error {row['error']:6.2f}  inconsistency {row['inconsistency']:.3f}"
              f"  orientation {row['orientation']:+.2f}  coverage {row['coverage']:.2f}  tear {row['tear']:.2f}",
              flush=True)
        if args.out:
            with open(args.out, "w", newline="") as stream:
                writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
                writer.writeheader()
                writer.writerows(rows)
    report(rows, args.fit)


if __name__ == "__main__":
    main()
