"""``batch`` in worker processes and on a Dask cluster (maps identical to the sequential run), its pair lists and
its summary.csv."""

from __future__ import annotations

import csv
import shutil
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from matcher import cli
from matcher.cli import batch

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "resources" / "samples"
QUICK = ["--features", "descriptors", "--k", "30", "--quiet"]


def run_cli(*argv) -> int:
    return cli.main([str(arg) for arg in argv])


def summary_rows(folder: Path) -> list[dict]:
    with (folder / batch.SUMMARY_NAME).open(newline="", encoding="utf-8") as stream:
        reader = csv.DictReader(stream)
        assert tuple(reader.fieldnames) == batch.SUMMARY_COLUMNS
        return list(reader)


def maps_of(folder: Path) -> dict[str, bytes]:
    return {path.name: path.read_bytes() for path in sorted(folder.glob("*.txt"))}


@pytest.fixture(scope="module")
def sample_folder(tmp_path_factory) -> Path:
    """The bundled sample pair (5000 and 4800 vertices) in a folder of their own."""
    folder = tmp_path_factory.mktemp("samples")
    for name in ("creature_a.off", "creature_b.off"):
        shutil.copy(SAMPLES / name, folder / name)
    return folder


@pytest.fixture(scope="module")
def sequential_maps(sample_folder, tmp_path_factory) -> dict[str, bytes]:
    """Both ordered sample pairs matched one after the other in this process, with a cache of their own."""
    out = tmp_path_factory.mktemp("sequential")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("CORRVIEW_CACHE", str(tmp_path_factory.mktemp("cache-sequential")))
        assert run_cli("batch", "--all-pairs", sample_folder, "-o", out, "--workers", "1", *QUICK) == 0
    maps = maps_of(out)
    assert sorted(maps) == ["creature_a__creature_b.txt", "creature_b__creature_a.txt"]
    return maps


def check_cache(root: Path) -> None:
    """Every cache entry whole (a readable .npz) and no temporary file left behind."""
    entries = list(root.rglob("*.npz"))
    assert entries, "the workers wrote no cache entries"
    assert not list(root.rglob("*.tmp"))
    for entry in entries:
        with np.load(entry, allow_pickle=False) as data:
            assert data.files
        assert zipfile.is_zipfile(entry)


def test_two_workers_give_the_sequential_maps_sharing_one_cold_cache(sample_folder, sequential_maps, tmp_path,
                                                                     monkeypatch):
    # Both pairs start at once on a cold cache, so both workers compute (and store) both meshes' operators at the
    # same time: the entries are replaced whole (os.replace), and the maps are those of the sequential run.
    cache = tmp_path / "cache"
    monkeypatch.setenv("CORRVIEW_CACHE", str(cache))
    out = tmp_path / "maps"
    assert run_cli("batch", "--all-pairs", sample_folder, "-o", out, "--workers", "2", *QUICK) == 0
    assert maps_of(out) == sequential_maps
    check_cache(cache)

    rows = {row["map"]: row for row in summary_rows(out)}
    assert sorted(rows) == sorted(sequential_maps)
    forward = rows["creature_a__creature_b.txt"]
    assert forward["pair"] == "creature_a.off -> creature_b.off" and forward["status"] == "ok"
    assert (forward["source_vertices"], forward["target_vertices"]) == ("5000", "4800")
    assert Path(forward["source"]) == (sample_folder / "creature_a.off").resolve()
    assert float(forward["seconds"]) > 0 and 0 <= float(forward["inconsistency"]) < 0.1
    assert float(forward["orientation"]) > 0.9 and forward["reliable"] == "yes" and forward["kept"]
    assert forward["error"] == ""

    # resumable: a second run skips both maps and leaves the summary as it was
    before = (out / batch.SUMMARY_NAME).read_text()
    assert run_cli("batch", "--all-pairs", sample_folder, "-o", out, "--workers", "2", *QUICK) == 0
    assert (out / batch.SUMMARY_NAME).read_text() == before


def test_a_local_dask_cluster_gives_the_sequential_maps(sample_folder, sequential_maps, tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))  # before the workers start: they inherit it
    workers_temp = tmp_path / "workers-temp"
    workers_temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(workers_temp))  # the workers' temporary folder, where their copies go
    out = tmp_path / "maps"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        with distributed.Client(cluster) as client:
            assert set(client.run(tempfile.gettempdir).values()) == {str(workers_temp)}
        assert run_cli("batch", "--all-pairs", sample_folder, "-o", out, "--scheduler", address, *QUICK) == 0
    assert maps_of(out) == sequential_maps
    assert sorted(row["map"] for row in summary_rows(out)) == sorted(sequential_maps)
    assert {row["status"] for row in summary_rows(out)} == {"ok"}
    # the workers matched copies of the files the client sent them (no shared file system needed; the copies:
    # test_the_workers_copies_are_removed_when_a_batch_ends), and removed them when the batch ended
    assert not (workers_temp / batch.COPIES_FOLDER).exists()
    assert not [path for path in workers_temp.rglob("*") if path.suffix == ".off"]


def test_the_workers_copies_are_removed_when_a_batch_ends(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    data = (SAMPLES / "creature_a.off").read_bytes()
    copy = Path(batch._local_copy("/elsewhere/creature_a.off", data, "batch-1"))
    other = Path(batch._local_copy("/elsewhere/creature_a.off", data, "batch-2"))
    assert copy.read_bytes() == data and copy.name == "creature_a.off" and copy != other
    assert batch._local_copy("/unreadable.off", None, "batch-1") == "/unreadable.off"
    batch._mesh(str(copy))
    assert any(key[0] == str(copy) for key in batch._MESHES)
    assert batch.remove_batch_copies("batch-1") == 1
    assert not copy.exists() and not any(key[0] == str(copy) for key in batch._MESHES)
    assert other.is_file(), "another batch's copies stay"
    assert batch.remove_batch_copies("batch-2") == 1
    assert not (tmp_path / batch.COPIES_FOLDER).exists()
    assert batch.remove_batch_copies("batch-2") == 0
    batch._MESHES.clear()


def _threads_here():
    import torch
    from threadpoolctl import threadpool_info

    return torch.get_num_threads(), {info["user_api"]: info["num_threads"] for info in threadpool_info()}


def test_a_worker_runs_its_share_of_the_threads():
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=batch._start_worker,
                             initargs=(1,)) as pool:
        torch_threads, pools = pool.submit(_threads_here).result()
    assert torch_threads == 1
    assert pools and set(pools.values()) == {1}, pools


# ----------------------------------------------------------------------------- pair lists and summary.csv


@pytest.fixture()
def small_meshes(tmp_path, monkeypatch) -> Path:
    """A folder with two 162-vertex sphere-like meshes and a text file that is not a mesh."""
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "meshes"
    folder.mkdir()
    sphere = trimesh.creation.icosphere(subdivisions=2)
    sphere.export(folder / "round.off")
    squashed = sphere.copy()
    squashed.vertices = sphere.vertices * np.array([1.3, 1.0, 0.8])
    squashed.export(folder / "squashed.obj")
    (folder / "notes.txt").write_text("not a mesh\n")
    return folder


def test_pair_lists_of_a_folder(small_meshes, tmp_path):
    labels = [spec.label for spec in batch.all_pairs(small_meshes)]
    assert labels == ["round.off -> squashed.obj", "squashed.obj -> round.off"]
    template = tmp_path / "template.off"
    shutil.copy(small_meshes / "round.off", template)
    assert [spec.label for spec in batch.pairs_to_template(template, small_meshes)] == [
        "round.off -> template.off", "squashed.obj -> template.off"]
    # the template itself, when in the folder, is not matched to itself
    assert [spec.label for spec in batch.pairs_to_template(small_meshes / "round.off", small_meshes)] == [
        "squashed.obj -> round.off"]


@pytest.mark.parametrize("arguments, expected", [
    (["pairs.txt", "--all-pairs", "{dir}"], "PAIRS and --all-pairs cannot be combined"),
    (["--all-pairs", "{dir}", "--to", "{dir}/round.off"], "--all-pairs and --to cannot be combined"),
    (["--to", "{dir}/round.off"], "--to TEMPLATE needs the folder"),
    ([], "give a PAIRS file, --all-pairs DIR or --to TEMPLATE DIR"),
    (["--all-pairs", "{dir}/nowhere"], "not a folder"),
    (["--to", "{dir}/nowhere.off", "{dir}"], "--to: no such file"),
    (["--all-pairs", "{empty}"], "--all-pairs needs at least two mesh files"),
    (["--all-pairs", "{dir}", "--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"],
     "--workers does not apply with --scheduler ADDRESS"),
])
def test_bad_pair_lists_give_one_error_line(small_meshes, tmp_path, capsys, arguments, expected):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "one.off").write_bytes((small_meshes / "round.off").read_bytes())
    argv = [a.format(dir=small_meshes, empty=tmp_path / "empty") for a in arguments]
    assert run_cli("batch", *argv, "-o", tmp_path / "out", *QUICK) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("corrview: error: ") and expected in err, err
    assert not (tmp_path / "out").exists()


def test_to_template_and_a_resumed_summary(small_meshes, tmp_path, capsys):
    template = small_meshes / "round.off"
    pairs = tmp_path / "pairs.txt"
    pairs.write_text(f"'{small_meshes / 'squashed.obj'}' '{template}'\n'{tmp_path / 'missing.off'}' '{template}'\n")
    out = tmp_path / "out"
    assert run_cli("batch", pairs, "-o", out, "--workers", "1", *QUICK) == 1
    assert "pairs.txt line 2 (missing.off -> round.off)" in capsys.readouterr().err
    rows = summary_rows(out)
    assert [(row["pair"], row["status"]) for row in rows] == [
        ("squashed.obj -> round.off", "ok"), ("missing.off -> round.off", "failed")]
    assert "missing.off" in rows[1]["error"] and rows[1]["source_vertices"] == ""
    assert rows[0]["source_vertices"] == rows[0]["target_vertices"] == "162"

    # the missing mesh appears: a rerun matches only it, and its row replaces the failed one
    trimesh.load(small_meshes / "squashed.obj", process=False).export(tmp_path / "missing.off")
    assert run_cli("batch", pairs, "-o", out, "--workers", "1", *QUICK) == 0
    assert "skipped squashed.obj -> round.off" in capsys.readouterr().err
    rows = summary_rows(out)
    assert [(row["pair"], row["status"]) for row in rows] == [
        ("squashed.obj -> round.off", "ok"), ("missing.off -> round.off", "ok")]

    # --to TEMPLATE DIR into the same folder: its one pair (the template left out) exists already
    assert run_cli("batch", "--to", template, small_meshes, "-o", out, "--workers", "1", *QUICK) == 0
    assert len(summary_rows(out)) == 2


def test_a_foreign_summary_file_is_an_error(small_meshes, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / batch.SUMMARY_NAME).write_text("name,score\na,1\n")
    assert run_cli("batch", "--all-pairs", small_meshes, "-o", out, "--workers", "1", *QUICK) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a batch summary" in err
    assert (out / batch.SUMMARY_NAME).read_text() == "name,score\na,1\n"
