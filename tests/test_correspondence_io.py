"""Round trips and bad-file diagnostics of matcher.io.correspondence_io."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.io

from matcher.io.correspondence_io import (
    FORMATS,
    CorrespondenceFileError,
    read_correspondence,
    read_vts,
    write_correspondence,
)

N_SOURCE, N_TARGET = 40, 55


def fake_mesh(n_vertices: int, file_name: str) -> SimpleNamespace:
    """The Mesh attributes correspondence_io relies on (input_vertices, path, name)."""
    return SimpleNamespace(
        input_vertices=np.zeros((n_vertices, 3)), path=Path("/data") / file_name, name=Path(file_name).stem
    )


@pytest.fixture
def correspondence() -> SimpleNamespace:
    rng = np.random.default_rng(0)
    return SimpleNamespace(
        source=fake_mesh(N_SOURCE, "cat 0.off"),
        target=fake_mesh(N_TARGET, "cat1.off"),
        source_to_target=rng.integers(0, N_TARGET, N_SOURCE).astype(np.int64),
        target_to_source=rng.integers(0, N_SOURCE, N_TARGET).astype(np.int64),
        C=rng.standard_normal((6, 5)),
        Q=rng.standard_normal((4, 3)) + 1j * rng.standard_normal((4, 3)),
    )


def read_checked(path, **counts):
    return read_correspondence(path, source_vertices=N_SOURCE, target_vertices=N_TARGET, **counts)


def assert_error(path, pattern, reader=read_checked, **kwargs):
    with pytest.raises(CorrespondenceFileError, match=pattern) as info:
        reader(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    return message


# ----------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_every_format(tmp_path, correspondence, fmt):
    path = write_correspondence(tmp_path / f"out.{fmt}", correspondence)
    loaded = read_checked(path)
    assert loaded.fmt == fmt
    assert loaded.direction == "source_to_target"
    assert loaded.source_to_target.dtype == np.int64
    np.testing.assert_array_equal(loaded.source_to_target, correspondence.source_to_target)
    assert not [p for p in tmp_path.iterdir() if p.name != f"out.{fmt}"], "temp file left behind"


def test_txt_header_fields(tmp_path, correspondence):
    path = write_correspondence(tmp_path / "out.txt", correspondence)
    lines = path.read_text().splitlines()
    header = [line for line in lines if line.startswith("#")]
    assert header[0] == "# corrview-correspondence 1"
    assert "# direction: source_to_target" in header
    assert "# index_base: 0" in header
    assert f"# source_vertices: {N_SOURCE}" in header
    assert f"# target_vertices: {N_TARGET}" in header
    assert "# source: cat 0.off" in header
    assert "# target: cat1.off" in header
    assert any(re.fullmatch(r"# program: corrview \S+", line) for line in header)
    body = [line for line in lines if not line.startswith("#")]
    assert body == [str(v) for v in correspondence.source_to_target]

    loaded = read_correspondence(path)
    assert loaded.header["source"] == "cat 0.off"
    assert loaded.header["target_vertices"] == str(N_TARGET)
    assert loaded.C is None and loaded.Q is None


def test_mat_holds_one_based_p2p_and_spectral_maps(tmp_path, correspondence):
    path = write_correspondence(tmp_path / "out.mat", correspondence)
    raw = scipy.io.loadmat(path)
    assert raw["p2p"].shape == (N_SOURCE, 1)
    np.testing.assert_array_equal(raw["p2p"][:, 0], correspondence.source_to_target + 1)
    assert int(raw["index_base"].squeeze()) == 1
    assert str(raw["direction"].squeeze()) == "source_to_target"

    loaded = read_checked(path)
    np.testing.assert_allclose(loaded.C, correspondence.C)
    np.testing.assert_allclose(loaded.Q, correspondence.Q)
    assert np.iscomplexobj(loaded.Q)
    assert loaded.header["source"] == "cat 0.off"
    assert loaded.header["source_vertices"] == str(N_SOURCE)


def test_map_file_is_one_based_without_header(tmp_path, correspondence):
    path = write_correspondence(tmp_path / "out.map", correspondence)
    lines = path.read_text().splitlines()
    assert lines == [str(v + 1) for v in correspondence.source_to_target]


def test_raw_array_with_explicit_format_and_mesh_labels(tmp_path):
    point_map = np.array([2, 0, 1, 1])
    path = write_correspondence(
        tmp_path / "map.dat", point_map, fmt="txt", source="a.off", target=fake_mesh(3, "b.ply")
    )
    loaded = read_correspondence(path, fmt="txt", source_vertices=4, target_vertices=3)
    np.testing.assert_array_equal(loaded.source_to_target, point_map)
    assert loaded.header["source"] == "a.off"
    assert loaded.header["target"] == "b.ply"
    assert loaded.header["source_vertices"] == "4"


def test_target_to_source_direction(tmp_path, correspondence):
    path = write_correspondence(tmp_path / "back.txt", correspondence, direction="target_to_source")
    loaded = read_checked(path)
    assert loaded.direction == "target_to_source"
    np.testing.assert_array_equal(loaded.target_to_source, correspondence.target_to_source)
    with pytest.raises(CorrespondenceFileError, match="target->source map"):
        _ = loaded.source_to_target
    with pytest.raises(ValueError, match="no header"):
        write_correspondence(tmp_path / "back.npy", correspondence, direction="target_to_source")


def test_overwrite_replaces_content(tmp_path):
    path = tmp_path / "out.txt"
    write_correspondence(path, np.array([0, 0, 0]))
    write_correspondence(path, np.array([1, 1]))
    np.testing.assert_array_equal(read_correspondence(path).source_to_target, [1, 1])


def test_write_rejects_inconsistent_maps(tmp_path, correspondence):
    with pytest.raises(ValueError, match="cannot tell the correspondence format"):
        write_correspondence(tmp_path / "out.xyz", correspondence)
    with pytest.raises(ValueError, match="integers"):
        write_correspondence(tmp_path / "out.txt", np.array([0.5, 1.0]))
    with pytest.raises(ValueError, match="target mesh has 3 vertices"):
        write_correspondence(tmp_path / "out.txt", np.array([0, 3]), target=fake_mesh(3, "t.off"))
    with pytest.raises(ValueError, match="source mesh has 5 vertices"):
        write_correspondence(tmp_path / "out.txt", np.array([0, 1]), source=fake_mesh(5, "s.off"))
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------- bad files


def write_lines(path: Path, values, header: str = "") -> Path:
    path.write_text(header + "".join(f"{v}\n" for v in values))
    return path


def test_non_integer_line(tmp_path):
    path = write_lines(tmp_path / "m.txt", [1, 2, "abc", 3])
    assert_error(path, r"line 3: 'abc' is not an integer", reader=read_correspondence)
    path = write_lines(tmp_path / "f.txt", [1, "2.5"])
    assert_error(path, r"line 2: '2.5' is not an integer", reader=read_correspondence)


def test_several_values_on_a_line(tmp_path):
    path = write_lines(tmp_path / "m.txt", ["0 4", "1 5"])
    assert_error(path, r"line 1: expected one vertex index, found 2 values", reader=read_correspondence)


def test_wrong_line_count(tmp_path):
    path = write_lines(tmp_path / "m.txt", range(N_SOURCE - 3))
    assert_error(path, rf"has {N_SOURCE - 3} vertex indices but the source mesh has {N_SOURCE} vertices")


def test_index_out_of_range(tmp_path):
    values = [0] * N_SOURCE
    values[7] = N_TARGET + 4
    path = write_lines(tmp_path / "m.txt", values, header="# comment line\n")
    assert_error(path, rf"vertex index {N_TARGET + 4} \(line 9\) is out of range .* {N_TARGET} vertices")


def test_swapped_direction(tmp_path):
    path = write_lines(tmp_path / "m.txt", np.arange(N_TARGET) % N_SOURCE)
    assert_error(path, r"looks like a target->source map \(direction swapped\?\)")
    path = write_correspondence(tmp_path / "m.npy", np.arange(N_TARGET) % N_SOURCE)
    assert_error(path, r"direction swapped\?")


def test_header_counts_swapped_against_meshes(tmp_path):
    path = write_correspondence(
        tmp_path / "m.txt", np.zeros(N_TARGET, dtype=int), source=fake_mesh(N_TARGET, "t.off"),
        target=fake_mesh(N_SOURCE, "s.off"),
    )
    assert_error(path, r"source and target swapped\?")


def test_header_count_differs_from_mesh(tmp_path):
    path = write_correspondence(tmp_path / "m.txt", np.zeros(N_SOURCE, dtype=int), target=fake_mesh(60, "t.off"))
    assert_error(path, rf"written for a target mesh with 60 vertices, but the target mesh has {N_TARGET}")


def test_truncated_file_against_its_header(tmp_path, correspondence):
    path = write_correspondence(tmp_path / "m.txt", correspondence)
    path.write_text("\n".join(path.read_text().splitlines()[:-5]) + "\n")
    assert_error(path, r"header says source_vertices: 40 \(truncated file\?\)", reader=read_correspondence)


def test_headerless_txt_that_looks_one_based(tmp_path):
    values = np.arange(1, N_SOURCE + 1) % N_TARGET + 1
    values[-1] = N_TARGET
    path = write_lines(tmp_path / "m.txt", values)
    assert_error(path, r"looks 1-based .*index_base: 1.*\.map")


def test_npy_that_looks_one_based(tmp_path):
    values = np.full(N_SOURCE, N_TARGET)
    np.save(tmp_path / "m.npy", values)
    assert_error(tmp_path / "m.npy", r"looks 1-based")


def test_map_and_vts_containing_zero(tmp_path):
    path = write_lines(tmp_path / "m.map", [3, 0, 2])
    assert_error(path, r"contains 0 \(line 2\) but is 1-based: 0-based file\?", reader=read_correspondence)
    path = write_lines(tmp_path / "gt.vts", [5, 0])
    assert_error(path, r"contains 0 .*0-based file\?", reader=read_vts)


def test_read_vts(tmp_path):
    path = write_lines(tmp_path / "gt.vts", [1, 5, 3])
    np.testing.assert_array_equal(read_vts(path, n_vertices=5), [0, 4, 2])
    assert_error(path, r"vertex index 5 \(line 2\) is out of range .* 4 vertices \(valid 1..4\)",
                 reader=read_vts, n_vertices=4)


def test_negative_index(tmp_path):
    path = write_lines(tmp_path / "m.txt", [0, -1, 2])
    assert_error(path, r"negative vertex index -1 \(line 2\)", reader=read_correspondence)


def test_empty_file(tmp_path):
    for name in ("m.txt", "m.map", "gt.vts"):
        (tmp_path / name).write_text("\n  \n")
        reader = read_vts if name.endswith(".vts") else read_correspondence
        assert_error(tmp_path / name, r"empty file", reader=reader)
    (tmp_path / "h.txt").write_text("# corrview-correspondence 1\n# direction: source_to_target\n")
    assert_error(tmp_path / "h.txt", r"contains no vertex indices", reader=read_correspondence)


def test_binary_garbage(tmp_path):
    garbage = bytes(range(256)) * 4
    for name, pattern in (("g.txt", r"binary data"), ("g.npy", r"not a NumPy \.npy"), ("g.mat", r"not a readable MATLAB")):
        (tmp_path / name).write_bytes(garbage)
        assert_error(tmp_path / name, pattern, reader=read_correspondence)


def test_npy_bad_contents(tmp_path):
    cases = {
        "nan.npy": (np.array([0.0, np.nan, 1.0]), r"contains NaN \(entry 1\)"),
        "frac.npy": (np.array([0.0, 1.0, 2.5]), r"non-integer values \(entry 2 is 2.5\)"),
        "grid.npy": (np.zeros((3, 4), dtype=int), r"shape \(3, 4\)"),
        "text.npy": (np.array(["a", "b"]), r"expected integer vertex indices"),
        "none.npy": (np.zeros(0, dtype=int), r"is empty"),
    }
    for name, (array, pattern) in cases.items():
        np.save(tmp_path / name, array)
        assert_error(tmp_path / name, pattern, reader=read_correspondence)
    with open(tmp_path / "arch.npy", "wb") as handle:
        np.savez(handle, a=np.arange(3))
    assert_error(tmp_path / "arch.npy", r"\.npz archive", reader=read_correspondence)


def test_npy_integral_floats_are_accepted(tmp_path):
    np.save(tmp_path / "m.npy", np.array([[2.0], [0.0], [1.0]]))
    np.testing.assert_array_equal(read_correspondence(tmp_path / "m.npy").source_to_target, [2, 0, 1])


def test_mat_without_p2p(tmp_path):
    scipy.io.savemat(tmp_path / "m.mat", {"T12": np.arange(3)})
    assert_error(tmp_path / "m.mat", r"no 'p2p' variable \(variables found: T12\)", reader=read_correspondence)


def test_unsupported_header_version_and_bad_header_values(tmp_path):
    write_lines(tmp_path / "v.txt", [0], header="# corrview-correspondence 7\n")
    assert_error(tmp_path / "v.txt", r"unsupported corrview-correspondence version '7'", reader=read_correspondence)
    write_lines(tmp_path / "b.txt", [0], header="# index_base: 2\n")
    assert_error(tmp_path / "b.txt", r"index_base must be 0 or 1", reader=read_correspondence)
    write_lines(tmp_path / "d.txt", [0], header="# direction: sideways\n")
    assert_error(tmp_path / "d.txt", r"unknown direction 'sideways'", reader=read_correspondence)


def test_one_based_txt_header_is_honoured(tmp_path):
    write_lines(tmp_path / "m.txt", [1, 3, 2], header="# index_base: 1\n")
    np.testing.assert_array_equal(
        read_correspondence(tmp_path / "m.txt", target_vertices=3).source_to_target, [0, 2, 1]
    )


def test_missing_file_and_unknown_extension(tmp_path):
    assert_error(tmp_path / "nothing.txt", r"no such file", reader=read_correspondence)
    (tmp_path / "m.csv").write_text("0\n")
    assert_error(tmp_path / "m.csv", r"cannot tell the correspondence format from '\.csv'", reader=read_correspondence)
