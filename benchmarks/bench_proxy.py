"""Large meshes matched in full vs through proxies (:mod:`matcher.pipeline.proxy`): time, peak memory, mean error.

    .venv/bin/python benchmarks/bench_proxy.py [--pair tr_reg_000 tr_reg_001] [--subdivisions 2] [--points 500]
                                               [--only 5k,full,proxy] [--features learned|descriptors]

A FAUST_r training pair (never the test shapes) is subdivided by midpoints (trimesh's ``subdivide``; twice: ~80k
vertices), in memory only. Midpoint subdivision keeps the surface and the original vertices' ids, so the ground truth
of the 5k shapes is the ground truth of the subdivided ones. Three cases, each in its own child process with a fresh
empty cache (cold: operators, features and meshes computed), so that its peak resident memory (``ru_maxrss``) is
its own and includes the imports:
  5k     the original pair, ``matcher.match``;
  full   the subdivided pair matched at full resolution (the proxy path switched off);
  proxy  the subdivided pair matched through ~5k-vertex proxies (what ``matcher.match`` does above
         ``Tuning.proxy_above``).
Times are those of the match (meshes built from arrays beforehand, imports excluded). Errors follow the protocol of
../shared/data/README.md (geodesic distance on the target divided by sqrt(its area), x100) on ``--points`` evenly
spaced template points, all three measured with heat-method geodesics on the subdivided target (the same surface as
the 5k target, whose vertices it keeps).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("CORRVIEW_DATA", ROOT.parent / "shared" / "data"))
FAUST = DATA / "FAUST_r"
CASES = ("5k", "full", "proxy")


def _meshes(names, subdivisions):
    """The pair as Mesh objects, subdivided ``subdivisions`` times (0: as in the files)."""
    import trimesh

    from matcher.geometry.mesh import load_mesh, mesh_from_arrays

    meshes = []
    for name in names:
        mesh = load_mesh(FAUST / f"{name}.off")
        if subdivisions:
            shape = trimesh.Trimesh(mesh.input_vertices, mesh.input_faces, process=False)
            for _ in range(subdivisions):
                shape = shape.subdivide()
            mesh = mesh_from_arrays(np.asarray(shape.vertices), np.asarray(shape.faces), name=f"{name}_x{subdivisions}")
        meshes.append(mesh)
    return meshes


def _child(case: str, names, subdivisions: int, features: str, out: Path) -> None:
    """Run one case and write its map and numbers to ``out`` (.npz + .json)."""
    import dataclasses

    from threadpoolctl import threadpool_limits

    import matcher  # noqa: F401  (imports outside the timed part)
    from matcher.pipeline import TUNING, matching
    from matcher.pipeline.context import RunContext
    from matcher.pipeline.proxy import correspondence_through_proxy
    from matcher.spectral.nearest import on_device, resolve_device

    source, target = _meshes(names, 0 if case == "5k" else subdivisions)
    options = {"features": features, "device": resolve_device("auto")}  # what match() resolves
    started = time.perf_counter()
    if case == "proxy":
        with threadpool_limits(limits=1, user_api="blas"), on_device(options["device"]):
            result = correspondence_through_proxy(
                source, target, lambda s, t, inner, marks: matching._match(s, t, inner, TUNING, options, marks),
                RunContext())
    else:
        tuning = TUNING
        if hasattr(TUNING, "proxy_above"):  # the full case: the proxy path switched off
            tuning = dataclasses.replace(TUNING, proxy_above=10**9)
        result = matching.match(source, target, tuning=tuning, **options)
    seconds = time.perf_counter() - started
    np.savez(out.with_suffix(".npz"), source_to_target=result.source_to_target)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out.with_suffix(".json").write_text(json.dumps({
        "case": case, "vertices": [source.n_vertices, target.n_vertices], "seconds": seconds, "peak_mb": peak_mb,
        "timings": result.timings, "feature_source": result.feature_source, "device": result.options.device,
        "notes": [note for note in result.warnings if "proxies" in note],
    }))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pair", nargs=2, default=["tr_reg_000", "tr_reg_001"])
    parser.add_argument("--subdivisions", type=int, default=2)
    parser.add_argument("--points", type=int, default=500)
    parser.add_argument("--only", default=",".join(CASES))
    parser.add_argument("--features", default="learned", choices=["learned", "descriptors"])
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if not FAUST.exists():
        print(f"benchmark data not found: {FAUST}")
        return 1
    numbers = [int(name.rsplit("_", 1)[-1]) for name in args.pair]
    if any(number >= 80 for number in numbers):
        parser.error("use FAUST_r training shapes (tr_reg_000 to tr_reg_079): the test shapes are for evaluation")
    if args.child:
        _child(args.child, args.pair, args.subdivisions, args.features, Path(args.out))
        return 0
    cases = [case for case in args.only.split(",") if case]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")

    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_proxy_") as folder:
        for case in cases:
            out = Path(folder) / case
            environment = dict(os.environ, CORRVIEW_CACHE=str(Path(folder) / f"cache_{case}"))
            command = [sys.executable, __file__, "--child", case, "--out", str(out), "--pair", *args.pair,
                       "--subdivisions", str(args.subdivisions), "--features", args.features]
            done = subprocess.run(command, env=environment, cwd=ROOT)
            if done.returncode:
                print(f"{case}: the child failed (exit status {done.returncode})")
                continue
            results[case] = json.loads(out.with_suffix(".json").read_text())
            results[case]["map"] = np.load(out.with_suffix(".npz"))["source_to_target"]
            print(f"{case}: {results[case]['seconds']:.1f} s, peak {results[case]['peak_mb']:.0f} MB", flush=True)

    from matcher.benchmark.evaluation import pair_error
    from matcher.geometry.geodesics import GEODESIC_METHOD, ground_truth_distances, surface_area

    source_vts, target_vts = (np.loadtxt(FAUST / "corres" / f"{name}.vts", dtype=np.int64) - 1 for name in args.pair)
    keep = np.linspace(0, len(source_vts) - 1, min(args.points, len(source_vts))).round().astype(np.int64)
    source_vts, target_vts = source_vts[keep], target_vts[keep]
    _, target = _meshes(args.pair, args.subdivisions)
    distances = ground_truth_distances(target.input_vertices, target.input_faces, target_vts, use_cache=False)
    area = surface_area(target.input_vertices, target.input_faces)
    print(f"\n{args.pair[0]} -> {args.pair[1]}, subdivided {args.subdivisions}x: {len(keep)} template points, "
          f"geodesics: {GEODESIC_METHOD}, on the subdivided target")
    print(f"{'case':<6} {'vertices':>15} {'seconds':>8} {'peak MB':>8} {'error x100':>11}  features, device")
    for case, row in results.items():
        error, _ = pair_error(row["map"], source_vts, target_vts, distances, area)
        vertices = "{} -> {}".format(*row["vertices"])
        print(f"{case:<6} {vertices:>15} {row['seconds']:>8.1f} {row['peak_mb']:>8.0f} {100 * error:>11.3f}  "
              f"{row['feature_source']}, {row.get('device', '?')}")
    for case, row in results.items():
        stages = ", ".join(f"{name} {value:.1f}" for name, value in row["timings"].items())
        print(f"  {case} stages (s): {stages}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
