"""Write the tuning set FAUST_r_train_remeshed: FAUST_r training shapes, remeshed unevenly, with ground truth.

FAUST_a is sampled unevenly (one part of each body is meshed about 3.6 times coarser than the rest) and
there is no training split of it, so settings for such meshings cannot be chosen on it without looking
at the test set. This script makes a stand-in from training shapes only: 20 of FAUST_r's ``tr_reg_000``-
``079`` (every fourth), each remeshed once (coarser in one random region) by :func:`matcher.geometry.remesh.density_varied_remesh` with seeds
that the training augmentation (``augment_remesh``, seeds ``[config seed, shape index, copy]``) does not
use. Ground truth: template point k goes to the new mesh's vertex nearest (in space) to the original's
``.vts`` vertex (the new vertices lie on the original surface).

    python benchmarks/make_density_tuning_set.py --data ../shared/data --out runs/tuning [--style full]
    python main.py evaluate --dataset FAUST_r_train_remeshed --data runs/tuning --pairs 40

``--style full`` remeshes the whole surface evenly before coarsening one region (``matcher.geometry.remesh.FAUST_A_LIKE``:
FAUST_a's fine part is evenly sampled too); write it to another data root, it has the same dataset name.

``--variants`` writes instead the density-invariance set (:func:`write_variants`): every training shape named by
``--shapes`` remeshed to several densities and meshings (:data:`VARIANTS`), each with its ground truth (``.vts`` and
``.sym.vts``) carried by the remeshing; ``benchmarks/bench_density.py`` matches them and prints the table:

    python benchmarks/make_density_tuning_set.py --variants --data ../shared/data --out /tmp/corrview-density

The output derives from the benchmark data: keep it outside the repository (never commit it).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from matcher.benchmark.evaluation import get_dataset  # noqa: E402
from matcher.geometry.mesh import load_mesh  # noqa: E402
from matcher.geometry.remesh import REMESH_STYLES, density_varied_remesh  # noqa: E402
from matcher.io.correspondence_io import read_vts  # noqa: E402

SHAPES = [f"tr_reg_{index:03d}" for index in range(0, 80, 4)]
SEED = 20261218   # not of the form [config seed, shape index, copy] used by the training augmentation
VARIANT_SHAPES = ("tr_reg_000", "tr_reg_021", "tr_reg_042", "tr_reg_063")  # 4 people in 4 poses (person = index // 10)


VARIANTS = ("iso2k", "iso5k", "iso20k", "iso100k", "aniso5k", "holes5k", "noise5k_0.1", "noise5k_0.5")
"""The density-invariance variants of a shape: isotropic remeshings at ~2k, 5k, 20k and 100k vertices; an anisotropic
one at ~5k (isotropic in a copy stretched 3x along a random direction, then unstretched: triangles ~3x longer one way
than the other); the 5k one with 3 small holes (faces within 2 % of the bounding-box diagonal of 3 random vertices
removed); the 5k one with Gaussian noise of 0.1 % and 0.5 % of the bounding-box diagonal (root-mean-square vertex
displacement)."""
VARIANT_SEED = 20261222
ANISOTROPY = 3.0
HOLES, HOLE_RADIUS = 3, 0.02


def isotropic_remesh(vertices: np.ndarray, faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The surface remeshed isotropically (Botsch-Kobbelt, gpytoolbox, new vertices projected onto it) to about
    ``n_vertices`` vertices: (vertices (n', 3), faces (m', 3)); the edge length is set from the area (a mesh of
    equilateral triangles of edge h covers ``sqrt(3) / 2 * n h^2``) and corrected once by the count reached."""
    import gpytoolbox

    from matcher.geometry.geodesics import surface_area

    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    edge = np.sqrt(2.0 * surface_area(vertices, faces) / (np.sqrt(3.0) * n_vertices))
    for _ in range(2):
        new_vertices, new_faces = gpytoolbox.remesh_botsch(vertices, faces, 10, float(edge), True)
        if abs(len(new_vertices) - n_vertices) <= 0.05 * n_vertices:
            break
        edge *= np.sqrt(len(new_vertices) / n_vertices)
    return np.asarray(new_vertices, dtype=np.float64), np.asarray(new_faces, dtype=np.int64)


def carried_vertices(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The vertex of a new meshing (``vertices`` (n, 3), ``faces`` (m, 3)) that carries each of ``points`` (p, 3) of
    the original surface: the corner of the face of its closest point with the largest barycentric weight; (p,)."""
    from matcher.pipeline.proxy import closest_points_on_surface

    face, weights = closest_points_on_surface(vertices, faces, points)
    return faces[face, weights.argmax(axis=1)]


def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used = np.unique(faces)
    renumber = np.full(len(vertices), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    return vertices[used], renumber[faces]


def make_variant(name: str, vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                 iso5k: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Variant ``name`` of :data:`VARIANTS` of the surface (``vertices``, ``faces``): (vertices, faces). ``iso5k``:
    the shape's iso5k variant, which the holes and noise variants start from."""
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    if name.startswith("iso"):
        return isotropic_remesh(vertices, faces, int(name[3:-1]) * 1000)
    if name == "aniso5k":
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        stretched = vertices + (ANISOTROPY - 1.0) * np.outer(vertices @ direction, direction)
        new_vertices, new_faces = isotropic_remesh(stretched, faces, 5000)
        return new_vertices - (1.0 - 1.0 / ANISOTROPY) * np.outer(new_vertices @ direction, direction), new_faces
    base_vertices, base_faces = iso5k
    if name == "holes5k":
        centres = base_vertices[rng.choice(len(base_vertices), HOLES, replace=False)]
        centroids = base_vertices[base_faces].mean(axis=1)
        near = (np.linalg.norm(centroids[:, None, :] - centres[None], axis=2) < HOLE_RADIUS * diagonal).any(axis=1)
        return _compact(base_vertices, base_faces[~near])
    if name.startswith("noise5k_"):
        percent = float(name.split("_")[1])
        sigma = percent / 100.0 * diagonal / np.sqrt(3.0)  # per coordinate: RMS displacement = percent of diagonal
        return base_vertices + rng.normal(scale=sigma, size=base_vertices.shape), base_faces
    raise ValueError(f"unknown variant {name!r} (known: {', '.join(VARIANTS)})")


def write_variants(data: Path, out: Path, shapes: list[str], variants=VARIANTS) -> None:
    """``out/<variant>/<shape>.ply`` (binary) with ``out/<variant>/corres/<shape>.vts`` and ``.sym.vts`` for each
    FAUST_r training shape of ``shapes`` and each of ``variants``; ``out/<variant>/<shape>.clean.ply`` beside the
    noise variants (the noise-free surface, same vertices, on which errors are measured). Files already written are
    kept."""
    originals = get_dataset("FAUST_r_train")
    for index, name in enumerate(shapes):
        if int(name.rsplit("_", 1)[-1]) >= 80:
            raise ValueError(f"{name}: a FAUST_r test shape (use tr_reg_000 to tr_reg_079)")
        mesh = load_mesh(originals.shape_path(data, name))
        vertices, faces = mesh.input_vertices, mesh.input_faces
        vts = read_vts(originals.vts_path(data, name), n_vertices=len(vertices))
        sym_vts = read_vts(originals.vts_path(data, name, symmetric=True), n_vertices=len(vertices))
        iso5k = None
        for variant_index, variant in enumerate(variants):
            folder = out / variant
            path = folder / f"{name}.ply"
            if path.is_file() and (folder / "corres" / f"{name}.sym.vts").is_file():
                continue
            rng = np.random.default_rng([VARIANT_SEED, index, variant_index])
            if variant in ("holes5k",) or variant.startswith("noise5k_"):
                if iso5k is None:
                    iso5k_path = out / "iso5k" / f"{name}.ply"
                    loaded = trimesh.load(iso5k_path, process=False) if iso5k_path.is_file() else None
                    iso5k = ((np.asarray(loaded.vertices), np.asarray(loaded.faces)) if loaded is not None
                             else make_variant("iso5k", vertices, faces, rng))
            started = time.perf_counter()
            new_vertices, new_faces = make_variant(variant, vertices, faces, rng, iso5k)
            if variant == "iso5k":
                iso5k = (new_vertices, new_faces)
            if variant.startswith("noise5k_"):  # the vertices of iso5k, displaced: the same ground truth
                carried = carried_vertices(*iso5k, vertices[vts]), carried_vertices(*iso5k, vertices[sym_vts])
            else:
                carried = carried_vertices(new_vertices, new_faces, vertices[vts]), \
                    carried_vertices(new_vertices, new_faces, vertices[sym_vts])
            (folder / "corres").mkdir(parents=True, exist_ok=True)
            trimesh.Trimesh(new_vertices, new_faces, process=False).export(path, encoding="binary")
            if variant.startswith("noise5k_"):
                trimesh.Trimesh(*iso5k, process=False).export(folder / f"{name}.clean.ply", encoding="binary")
            for suffix, ids in ((".vts", carried[0]), (".sym.vts", carried[1])):
                (folder / "corres" / f"{name}{suffix}").write_text("".join(f"{i + 1}\n" for i in ids))
            print(f"{variant}/{name}: {len(vertices)} -> {len(new_vertices)} vertices "
                  f"({time.perf_counter() - started:.1f} s)", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data"), help="benchmark data folder")
    parser.add_argument("--out", type=Path, required=True, help="data root to write (outside the repository)")
    parser.add_argument("--style", choices=sorted(REMESH_STYLES), default="partial",
                        help="partial: the shape's own vertices outside the coarse region (the set the shipped model was chosen on); "
                             "full: the whole surface remeshed evenly first, like FAUST_a (matcher.geometry.remesh.FAUST_A_LIKE)")
    parser.add_argument("--variants", action="store_true",
                        help="write the density-invariance variants (VARIANTS) of --shapes instead")
    parser.add_argument("--shapes", nargs="+", default=list(VARIANT_SHAPES),
                        help="FAUST_r training shapes of --variants")
    args = parser.parse_args(argv)
    if args.variants:
        write_variants(args.data, args.out, args.shapes)
        return 0
    originals = get_dataset("FAUST_r_train")
    spec = get_dataset("FAUST_r_train_remeshed")
    shape_dir = spec.folder(args.out) / spec.shape_folder
    corres_dir = spec.folder(args.out) / "corres"
    shape_dir.mkdir(parents=True, exist_ok=True)
    corres_dir.mkdir(parents=True, exist_ok=True)
    for index, name in enumerate(SHAPES):
        mesh = load_mesh(originals.shape_path(args.data, name))
        vertices, faces = mesh.input_vertices, mesh.input_faces
        new_vertices, new_faces = density_varied_remesh(vertices, faces, np.random.default_rng([SEED, index]),
                                                        **REMESH_STYLES[args.style])
        vts = read_vts(originals.vts_path(args.data, name), n_vertices=len(vertices))
        _, nearest = cKDTree(new_vertices).query(vertices[vts])
        trimesh.Trimesh(new_vertices, new_faces, process=False).export(shape_dir / f"{name}.off")
        (corres_dir / f"{name}.vts").write_text("".join(f"{i + 1}\n" for i in nearest))
        print(f"{name}: {len(vertices)} -> {len(new_vertices)} vertices", flush=True)
    print(f"wrote {len(SHAPES)} shapes to {spec.folder(args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
