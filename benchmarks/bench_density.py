"""Density invariance: the same FAUST_r training pairs matched at several densities and meshings, with the protocol's
mean error (x100) and flips per cell.

    python benchmarks/make_density_tuning_set.py --variants --data ../shared/data --out /tmp/corrview-density
    python benchmarks/bench_density.py --variants-dir /tmp/corrview-density [--points 300] [--cells iso5k:iso5k,...]

The variants (``make_density_tuning_set.py --variants``, :data:`VARIANTS` there) are training shapes only, remeshed
isotropically to ~2k, 5k, 20k and 100k vertices, anisotropically at ~5k, with small holes and with Gaussian noise,
their ground truth carried by the remeshing (closest point, the corner of largest barycentric weight). A cell
``A:B`` matches every pair of :data:`PAIRS` from its source's variant A to its target's variant B (``orig``: the
FAUST_r files themselves) with the default options, in this process, with one operator cache for all cells (under
``--variants-dir``; the maps are kept there too, so that a rerun only evaluates).

Errors follow ../shared/data/README.md (heat-method geodesic distance on the target, divided by sqrt(its area), x100),
measured for every cell on the ORIGINAL FAUST_r target with its exact ground truth, so that every cell shares one
yardstick: each of ``--points`` evenly spaced template points (a vertex of the original source) is located on the
source variant's surface (closest point, barycentric weights), its image is the weighted mean of its face corners'
images (vertices of the target variant), and that point is snapped to the nearest vertex of the original target.
Scoring on the variants' own carried ground truth instead adds the carrying's own error (up to half an edge on each
side: ~0.3-0.6 at 5k, more at 2k), which differs with the density and would blur the comparison. Noise variants are
located and scored on their noise-free surface (the same vertices). A pair is flipped when its error against the
mirrored ground truth (the source's ``.sym.vts``) is below its error against the direct one. Each cell is compared
with ``iso5k:iso5k``: the target is every cell within 15 % of its error and no flip that it lacks. Results also go to
``<variants-dir>/density_results.json``.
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
    """Paths and surfaces of the variants: ``mesh(variant, name)`` (the file matched) and ``clean(variant, name)``
    (vertices, faces of the noise-free surface with the same vertices), and of the FAUST_r originals:
    ``original(name)`` (vertices, faces) and ``ground_truth(name, symmetric)`` (0-based (k,) int64)."""

    def __init__(self, variants_dir: Path, data: Path):
        self.variants_dir, self.data = variants_dir, data

    def mesh(self, variant: str, name: str) -> Path:
        if variant == "orig":
            return self.data / "FAUST_r" / f"{name}.off"
        return self.variants_dir / variant / f"{name}.ply"

    def clean(self, variant: str, name: str) -> tuple[np.ndarray, np.ndarray]:
        path = self.mesh(variant, name)
        clean = path.with_suffix(".clean.ply")
        return _arrays(clean if clean.is_file() else path)

    def original(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        return _arrays(self.mesh("orig", name))

    def ground_truth(self, name: str, symmetric: bool = False) -> np.ndarray:
        return np.loadtxt(self.data / "FAUST_r" / "corres" / f"{name}{'.sym' if symmetric else ''}.vts",
                          dtype=np.int64) - 1


def _arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a mesh file, in the file's own numbering."""
    from matcher.geometry.mesh import load_mesh

    mesh = load_mesh(path)
    return mesh.input_vertices, mesh.input_faces


def images_on_original(map_ST: np.ndarray, source_variant: tuple[np.ndarray, np.ndarray],
                       target_variant_vertices: np.ndarray, target_original: np.ndarray,
                       points: np.ndarray) -> np.ndarray:
    """The vertex of the original target (vertices ``target_original`` (n_T0, 3)) where the map (``map_ST`` (n_S,),
    source variant -> target variant) sends each of ``points`` (p, 3) on the source variant's surface
    (``source_variant``: vertices, faces): the barycentric mean of its closest point's face corners' images (positions
    ``target_variant_vertices``), snapped to the nearest original vertex; (p,) int64."""
    from scipy.spatial import cKDTree

    from matcher.pipeline.proxy import closest_points_on_surface

    vertices, faces = source_variant
    face, weights = closest_points_on_surface(vertices, faces, points)
    images = target_variant_vertices[map_ST[faces[face]]]  # (p, 3 corners, 3)
    landing = np.einsum("pk,pkd->pd", weights, images)
    return cKDTree(target_original).query(landing)[1].astype(np.int64)


def run_cell(cell: str, shapes: Shapes, points: int, distances_of: dict, maps_dir: Path,
             proxy_vertices: int | None = None) -> list[dict]:
    """Every pair of PAIRS matched for ``cell`` ('A:B'; a map kept in ``maps_dir`` from an earlier run is reused):
    one dict per pair (error, sym_error, flipped, vertices, seconds, kept, device). ``proxy_vertices``: the proxies'
    size (``Tuning.proxy_vertices``) instead of the shipped one."""
    import dataclasses

    from matcher import match
    from matcher.geometry.geodesics import ground_truth_distances, surface_area
    from matcher.pipeline.tuning import TUNING

    tuning = TUNING if proxy_vertices is None else dataclasses.replace(TUNING, proxy_vertices=proxy_vertices)

    source_variant, target_variant = cell.split(":")
    rows = []
    for source, target in PAIRS:
        variant_name = cell.replace(":", "__") + ("" if proxy_vertices is None else f"__proxy{proxy_vertices}")
        saved = maps_dir / variant_name / f"{source}__{target}.json"
        if saved.is_file():
            row = json.loads(saved.read_text())
            map_ST = np.load(saved.with_suffix(".npy"))
        else:
            started = time.perf_counter()
            result = match(shapes.mesh(source_variant, source), shapes.mesh(target_variant, target), tuning=tuning)
            map_ST = result.source_to_target
            row = {"pair": f"{source} -> {target}", "seconds": time.perf_counter() - started,
                   "kept": result.trace.kept, "device": result.options.device,
                   "vertices": [result.source.n_input_vertices, result.target.n_input_vertices]}
            saved.parent.mkdir(parents=True, exist_ok=True)
            np.save(saved.with_suffix(".npy"), map_ST)
            saved.write_text(json.dumps(row))
        source_vts, source_sym = shapes.ground_truth(source), shapes.ground_truth(source, symmetric=True)
        target_vts = shapes.ground_truth(target)
        keep = np.linspace(0, len(target_vts) - 1, min(points, len(target_vts))).round().astype(np.int64)
        if target not in distances_of:
            vertices, faces = shapes.original(target)
            distances_of[target] = (vertices, ground_truth_distances(vertices, faces, target_vts[keep]),
                                    surface_area(vertices, faces))
        target_original, distances, area = distances_of[target]
        source_original = shapes.original(source)[0]
        source_surface = shapes.clean(source_variant, source)
        target_positions = shapes.clean(target_variant, target)[0]
        errors = {}
        for name, ids in (("error", source_vts[keep]), ("sym_error", source_sym[keep])):
            landed = images_on_original(map_ST, source_surface, target_positions, target_original,
                                        source_original[ids])
            rows_of = distances.rows_of(target_vts[keep])
            errors[name] = 100 * float(np.asarray(distances.distances[rows_of, landed]).mean()) / np.sqrt(area)
        row.update(errors, flipped=bool(errors["sym_error"] < errors["error"]))
        rows.append(row)
        print(f"  {cell} {source} -> {target}: {row['error']:.2f} (sym {row['sym_error']:.2f}), "
              f"{row['vertices'][0]} -> {row['vertices'][1]} vertices, {row['seconds']:.1f} s", flush=True)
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
    parser.add_argument("--proxy-vertices", type=int, default=None,
                        help="proxies of this many vertices instead of Tuning.proxy_vertices (its maps kept apart)")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    os.environ.setdefault("CORRVIEW_CACHE", str(args.variants_dir / "cache"))
    shapes = Shapes(args.variants_dir, args.data)
    out = args.variants_dir / "density_results.json"
    results = {}
    distances_of = {}
    print(f"bench_density: {len(PAIRS)} FAUST_r training pairs, {args.points} template points, load average "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    for cell in [cell for cell in args.cells.split(",") if cell]:
        results[cell] = run_cell(cell, shapes, args.points, distances_of, args.variants_dir / "maps",
                                 args.proxy_vertices)
        if args.proxy_vertices is None:
            out.write_text(json.dumps(results, indent=1))
    results = {cell: results[cell] for cell in CELLS if cell in results} | results
    print_table(results)
    print(f"device: {sorted({row['device'] for rows in results.values() for row in rows})}; load average "
          f"{os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
