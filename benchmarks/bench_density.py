"""Density invariance: the same FAUST_r training pairs matched at several densities and meshings, with the protocol's
mean error (x100) and flips per cell.

    python benchmarks/make_density_tuning_set.py --variants --data ../shared/data --out /tmp/corrview-density
    python benchmarks/bench_density.py --variants-dir /tmp/corrview-density [--points 300] [--cells iso5k:iso5k,...]

The variants (``make_density_tuning_set.py --variants``, :data:`VARIANTS` there) are training shapes only, remeshed
isotropically to ~2k, 5k, 20k and 100k vertices, anisotropically at ~5k, with small holes and with Gaussian noise,
their ground truth carried by the remeshing (closest point, the corner of largest barycentric weight). A cell
``A:B`` matches every pair of :data:`PAIRS` from its source's variant A to its target's variant B (``orig``: the
FAUST_r files themselves) with the default options, in this process, with one operator cache for all cells (under
``--variants-dir``). Errors follow ../shared/data/README.md (heat-method geodesic distance on the target, divided by
sqrt(its area), x100) on ``--points`` evenly spaced template points; for the noise variants on the noise-free surface
with the same vertices. A pair is flipped when its error against the mirrored ground truth (``.sym.vts``) is below
its error against the direct one. Each cell is compared with ``iso5k:iso5k``: the target is every cell within 15 %
of its error and no flip that it lacks. Results also go to ``<variants-dir>/density_results.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("CORRVIEW_DATA", ROOT.parent / "shared" / "data"))
PAIRS = (("tr_reg_000", "tr_reg_021"), ("tr_reg_021", "tr_reg_042"), ("tr_reg_042", "tr_reg_063"),
         ("tr_reg_063", "tr_reg_000"))
CELLS = ("orig:orig", "iso5k:iso5k", "iso2k:iso2k", "iso20k:iso20k", "iso100k:iso100k", "iso5k:iso100k",
         "iso100k:iso5k", "iso5k:aniso5k", "aniso5k:aniso5k", "holes5k:holes5k", "noise5k_0.1:noise5k_0.1",
         "noise5k_0.5:noise5k_0.5")
REFERENCE = "iso5k:iso5k"
TOLERANCE = 0.15


class Shapes:
    """Paths and ground truth of the variants: ``mesh(variant, name)``, ``ground_truth(variant, name, symmetric)``
    (0-based (k,) int64) and ``surface(variant, name)`` (vertices, faces of the surface errors are measured on)."""

    def __init__(self, variants_dir: Path, data: Path):
        self.variants_dir, self.data = variants_dir, data

    def mesh(self, variant: str, name: str) -> Path:
        if variant == "orig":
            return self.data / "FAUST_r" / f"{name}.off"
        return self.variants_dir / variant / f"{name}.ply"

    def ground_truth(self, variant: str, name: str, symmetric: bool = False) -> np.ndarray:
        folder = self.data / "FAUST_r" / "corres" if variant == "orig" else self.variants_dir / variant / "corres"
        return np.loadtxt(folder / f"{name}{'.sym' if symmetric else ''}.vts", dtype=np.int64) - 1

    def surface(self, variant: str, name: str) -> tuple[np.ndarray, np.ndarray]:
        from matcher.geometry.mesh import load_mesh

        path = self.mesh(variant, name)
        clean = path.with_suffix(".clean.ply")
        mesh = load_mesh(clean if clean.is_file() else path)
        return mesh.input_vertices, mesh.input_faces


def run_cell(cell: str, shapes: Shapes, points: int, distances_of: dict) -> list[dict]:
    """Every pair of PAIRS matched for ``cell`` ('A:B'): one dict per pair (error, sym_error, flipped, vertices,
    seconds, kept)."""
    from matcher import match
    from matcher.benchmark.evaluation import pair_error
    from matcher.geometry.geodesics import ground_truth_distances, surface_area

    source_variant, target_variant = cell.split(":")
    rows = []
    for source, target in PAIRS:
        started = time.perf_counter()
        result = match(shapes.mesh(source_variant, source), shapes.mesh(target_variant, target))
        seconds = time.perf_counter() - started
        source_vts = shapes.ground_truth(source_variant, source)
        source_sym = shapes.ground_truth(source_variant, source, symmetric=True)
        target_vts = shapes.ground_truth(target_variant, target)
        keep = np.linspace(0, len(target_vts) - 1, min(points, len(target_vts))).round().astype(np.int64)
        key = (target_variant, target)
        if key not in distances_of:
            vertices, faces = shapes.surface(target_variant, target)
            distances_of[key] = (ground_truth_distances(vertices, faces, target_vts[keep]),
                                 surface_area(vertices, faces))
        distances, area = distances_of[key]
        error, _ = pair_error(result.source_to_target, source_vts[keep], target_vts[keep], distances, area)
        sym_error, _ = pair_error(result.source_to_target, source_sym[keep], target_vts[keep], distances, area)
        rows.append({"pair": f"{source} -> {target}", "error": 100 * error, "sym_error": 100 * sym_error,
                     "flipped": bool(sym_error < error), "seconds": seconds, "kept": result.trace.kept,
                     "vertices": [result.source.n_input_vertices, result.target.n_input_vertices],
                     "device": result.options.device})
        print(f"  {cell} {source} -> {target}: {100 * error:.2f} (sym {100 * sym_error:.2f}), "
              f"{rows[-1]['vertices'][0]} -> {rows[-1]['vertices'][1]} vertices, {seconds:.1f} s", flush=True)
    return rows


def print_table(results: dict) -> None:
    reference = results.get(REFERENCE)
    reference_error = np.mean([row["error"] for row in reference]) if reference else None
    reference_flips = {row["pair"] for row in reference if row["flipped"]} if reference else set()
    print(f"\n| source : target | vertices | mean error x100 | vs {REFERENCE} | flipped | per pair | verdict |")
    print("|---|---|---|---|---|---|---|")
    for cell, rows in results.items():
        mean = float(np.mean([row["error"] for row in rows]))
        flips = [row["pair"] for row in rows if row["flipped"]]
        ratio = f"{mean / reference_error - 1:+.1%}" if reference_error else "-"
        new_flips = [pair for pair in flips if pair not in reference_flips]
        ok = reference_error is not None and abs(mean / reference_error - 1) <= TOLERANCE and not new_flips
        vertices = "{:.0f}k : {:.0f}k".format(*(np.mean([row["vertices"][i] for row in rows]) / 1000 for i in (0, 1)))
        per_pair = " / ".join(f"{row['error']:.2f}" for row in rows)
        print(f"| {cell} | {vertices} | {mean:.2f} | {ratio} | {len(flips)} | {per_pair} | "
              f"{'ok' if ok else 'MISSES'} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants-dir", type=Path, required=True, help="the folder make_density_tuning_set.py "
                        "--variants wrote (outside the repository)")
    parser.add_argument("--data", type=Path, default=DATA)
    parser.add_argument("--points", type=int, default=300, help="template points per pair (evenly spaced)")
    parser.add_argument("--cells", default=",".join(CELLS), help="comma-separated SOURCE:TARGET variants")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    os.environ.setdefault("CORRVIEW_CACHE", str(args.variants_dir / "cache"))
    shapes = Shapes(args.variants_dir, args.data)
    out = args.variants_dir / "density_results.json"
    results = json.loads(out.read_text()) if out.is_file() else {}
    distances_of = {}
    print(f"bench_density: {len(PAIRS)} FAUST_r training pairs, {args.points} template points, load average "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    for cell in [cell for cell in args.cells.split(",") if cell]:
        if cell in results:
            continue
        results[cell] = run_cell(cell, shapes, args.points, distances_of)
        out.write_text(json.dumps(results, indent=1))
    results = {cell: results[cell] for cell in CELLS if cell in results} | results
    print_table(results)
    print(f"device: {sorted({row['device'] for rows in results.values() for row in rows})}; load average "
          f"{os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
