"""The benchmark datasets of the evaluation protocol: where their files are and which pairs are tested.

Kept apart from :mod:`matcher.benchmark.evaluation` (which imports matplotlib and the matcher) so that the
command line can list the dataset names without importing either.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["DATASETS", "Dataset", "get_dataset"]


@dataclass(frozen=True)
class Dataset:
    """Where one benchmark's files are and which pairs it is tested on.

    Shapes are ``<data_root>/<directory>/<shape_folder>/<shape>.off``, ground truth
    ``<data_root>/<directory>/corres/<shape>.vts`` (and ``<shape>.sym.vts`` when `has_symmetry`); the
    directory is `name` unless `directory` says otherwise. Test pairs: the lines of `pairs_file` when set,
    else all ordered pairs of distinct shapes among `test_shapes` (or, when that is None, all ``.off``
    files of the shape folder), in sorted order. `tuning`: a set of *training* shapes, for choosing
    settings without looking at the test sets (its numbers are not benchmark results); its pairs come in a fixed
    shuffled order (seed 0), so that ``--pairs N`` picks N varied pairs rather than N pairs of a few sources.
    """

    name: str
    shape_folder: str
    has_symmetry: bool
    test_shapes: tuple[str, ...] | None = None
    pairs_file: str | None = None
    directory: str | None = None
    tuning: bool = False

    def folder(self, data_root: os.PathLike | str) -> Path:
        return Path(data_root) / (self.directory or self.name)

    def shape_path(self, data_root: os.PathLike | str, shape: str) -> Path:
        return self.folder(data_root) / self.shape_folder / f"{shape}.off"

    def vts_path(self, data_root: os.PathLike | str, shape: str, *, symmetric: bool = False) -> Path:
        suffix = ".sym.vts" if symmetric else ".vts"
        return self.folder(data_root) / "corres" / f"{shape}{suffix}"

    def test_pairs(self, data_root: os.PathLike | str) -> list[tuple[str, str]]:
        """The protocol's (source, target) shape names, in a fixed order."""
        folder = self.folder(data_root)
        if not folder.is_dir():
            raise ValueError(f"{folder}: dataset folder not found")
        if self.pairs_file is not None:
            return _read_pairs_file(folder / self.pairs_file)
        if self.test_shapes is not None:
            shapes = list(self.test_shapes)
        else:
            shapes = sorted(path.stem for path in (folder / self.shape_folder).glob("*.off"))
            if not shapes:
                raise ValueError(f"{folder / self.shape_folder}: no .off meshes found")
        pairs = list(itertools.permutations(shapes, 2))
        if self.tuning:
            pairs = [pairs[i] for i in np.random.default_rng(0).permutation(len(pairs))]
        return pairs


DATASETS: dict[str, Dataset] = {
    dataset.name: dataset
    for dataset in (
        Dataset("SMAL_r", "shapes_test", has_symmetry=False),
        Dataset(
            "FAUST_r",
            "",
            has_symmetry=True,
            test_shapes=tuple(f"tr_reg_{index:03d}" for index in range(80, 100)),
        ),
        Dataset("TOSCA_r", "", has_symmetry=True, pairs_file="test_pairs.txt"),
        Dataset("FAUST_a", "shapes_test", has_symmetry=False),
        Dataset("SCAPE_a", "shapes_test", has_symmetry=False),
        # tuning sets: the training shapes (choose settings here with `--pairs 40`, never on the test sets)
        Dataset("SMAL_r_train", "shapes_train", has_symmetry=False, directory="SMAL_r", tuning=True),
        Dataset(
            "FAUST_r_train",
            "",
            has_symmetry=True,
            test_shapes=tuple(f"tr_reg_{index:03d}" for index in range(80)),
            directory="FAUST_r",
            tuning=True,
        ),
        # 20 FAUST_r training shapes remeshed unevenly like FAUST_a; written by benchmarks/make_density_tuning_set.py
        # into a data root of its own (it derives from the benchmark data: never in the repository)
        Dataset("FAUST_r_train_remeshed", "shapes", has_symmetry=False, tuning=True),
    )
}


def get_dataset(name: str) -> Dataset:
    """The dataset called `name` (case-insensitive); ValueError naming the known ones otherwise."""
    for dataset in DATASETS.values():
        if dataset.name.lower() == name.lower():
            return dataset
    raise ValueError(f"unknown dataset {name!r} (known: {', '.join(DATASETS)})")


def _read_pairs_file(path: Path) -> list[tuple[str, str]]:
    if not path.is_file():
        raise ValueError(f"{path}: test pairs file not found")
    pairs = []
    for line_number, line in enumerate(path.read_text().splitlines(), start=1):
        names = line.split()
        if not names:
            continue
        if len(names) != 2:
            raise ValueError(f"{path}: line {line_number}: expected two shape names, got {len(names)}")
        pairs.append((names[0], names[1]))
    return pairs
