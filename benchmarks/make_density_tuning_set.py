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

The output derives from the benchmark data: keep it outside the repository (never commit it).
"""
from __future__ import annotations

import argparse
import sys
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data"), help="benchmark data folder")
    parser.add_argument("--out", type=Path, required=True, help="data root to write (outside the repository)")
    parser.add_argument("--style", choices=sorted(REMESH_STYLES), default="partial",
                        help="partial: the shape's own vertices outside the coarse region (the set the shipped model was chosen on); "
                             "full: the whole surface remeshed evenly first, like FAUST_a (matcher.geometry.remesh.FAUST_A_LIKE)")
    args = parser.parse_args(argv)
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
