"""Write the sample pair resources/samples/creature_{a,b}.off with its ground truth.

The files follow the dataset convention of shared/data/README.md, with mesh A's vertices as the
template points: creature_a.vts is 1..nA, creature_b.vts line k is the (1-based) vertex of B matching
vertex k of A, creature_a.sym.vts line k is the vertex of A matching the mirror image of vertex k of A,
and creature_b.sym.vts line k the vertex of B matching it. Deterministic: running it twice gives
identical files.

Usage: python scripts/make_samples.py [--output DIR] [--vertices-a N] [--vertices-b N] [--seed S]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from matcher.benchmark.synthetic import make_creature_pair, mirror_correspondence  # noqa: E402

DEFAULT_OUTPUT = ROOT / "resources" / "samples"


def write_off(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write vertices (n, 3) and triangles (m, 3), 0-based, as an OFF file with fixed precision."""
    lines = ["OFF", f"{len(vertices)} {len(faces)} 0"]
    lines += [f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices.tolist()]
    lines += [f"3 {a} {b} {c}" for a, b, c in faces.tolist()]
    path.write_text("\n".join(lines) + "\n")


def write_vts(path: Path, indices: np.ndarray) -> None:
    """Write 0-based vertex indices (k,) as a 1-based .vts file, one index per line."""
    path.write_text("".join(f"{i + 1}\n" for i in indices.tolist()))


def write_samples(output: Path, n_vertices_a: int = 5000, n_vertices_b: int = 4800, seed: int = 0) -> list[Path]:
    """Generate the creature pair and write its meshes and ground truth into output; returns the paths."""
    pair = make_creature_pair(n_vertices_a, n_vertices_b, seed)
    output.mkdir(parents=True, exist_ok=True)
    files = {
        "creature_a.off": lambda p: write_off(p, pair.vertices_a, pair.faces_a),
        "creature_b.off": lambda p: write_off(p, pair.vertices_b, pair.faces_b),
        "creature_a.vts": lambda p: write_vts(p, np.arange(len(pair.vertices_a))),
        "creature_b.vts": lambda p: write_vts(p, pair.gt_ab),
        "creature_a.sym.vts": lambda p: write_vts(p, mirror_correspondence(pair.vertices_a)),
        "creature_b.sym.vts": lambda p: write_vts(p, pair.gt_ab_mirror),
    }
    paths = []
    for name, write in files.items():
        write(output / name)
        paths.append(output / name)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help="folder to write (default: %(default)s)")
    parser.add_argument("--vertices-a", type=int, default=5000, help="vertex count of mesh A")
    parser.add_argument("--vertices-b", type=int, default=4800, help="vertex count of mesh B")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        paths = write_samples(args.output, args.vertices_a, args.vertices_b, args.seed)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
