"""End-to-end runs of the matcher's command-line sub-commands on small generated meshes."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from matcher import cli
from matcher.io.correspondence_io import read_correspondence

REPO = Path(__file__).resolve().parents[1]
FAST = ["--features", "descriptors", "--k", "30", "--quiet"]


@pytest.fixture(scope="module")
def meshes(tmp_path_factory) -> dict[str, Path]:
    """Two sphere-like meshes (642 and 642 vertices, one bent), one with a space in its name, and a broken one."""
    folder = tmp_path_factory.mktemp("meshes")
    sphere = trimesh.creation.icosphere(subdivisions=3)
    bumpy = sphere.copy()
    x, y, z = bumpy.vertices.T
    bumpy.vertices = np.column_stack([1.3 * x, y + 0.2 * x**2, 0.8 * z + 0.1 * np.sin(3 * y)])
    paths = {"sphere": folder / "sphere.off", "bumpy": folder / "bumpy shape.off", "broken": folder / "broken.off"}
    sphere.export(paths["sphere"])
    bumpy.export(paths["bumpy"])
    paths["broken"].write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    return paths


@pytest.fixture(autouse=True)
def private_cache(tmp_path_factory, monkeypatch):
    """Keep operator cache entries of these tests out of the user's cache."""
    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path_factory.getbasetemp() / "operator-cache"))


def n_vertices(path: Path) -> int:
    return len(trimesh.load(path, process=False).vertices)


def run_cli(*argv) -> int:
    return cli.main([str(arg) for arg in argv])


def entry_point() -> list[str]:
    """The program as a user starts it: main.py when present, else this module."""
    if (REPO / "main.py").exists():
        return [sys.executable, str(REPO / "main.py")]
    return [sys.executable, "-m", "matcher.cli"]


# ----------------------------------------------------------------------------- match


def test_match_subprocess_bad_input_gives_one_line_and_no_traceback(meshes, tmp_path):
    bad = subprocess.run(
        [*entry_point(), "match", tmp_path / "missing.off", meshes["bumpy"], "-o", tmp_path / "x.txt", *FAST],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=120,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert bad.stderr.count("\n") == 1 and bad.stderr.startswith("corrview: error: ")
    assert "missing.off" in bad.stderr
    assert not (tmp_path / "x.txt").exists()


def test_match_writes_a_readable_txt_with_header(meshes, tmp_path, capsys):
    output = tmp_path / "sphere_to_bumpy.txt"
    assert run_cli("match", meshes["sphere"], meshes["bumpy"], "-o", output, "--features", "descriptors",
                   "--k", "30", "--no-refine") == 0
    out = capsys.readouterr().out
    assert out.startswith("matched sphere.off (642 vertices) -> bumpy shape.off (642 vertices)")
    assert re.search(r"with descriptors features \(round-trip inconsistency \d\.\d{3}, orientation agreement [+-]\d\.\d\d\)", out)
    assert f"wrote {output}" in out
    n_source, n_target = n_vertices(meshes["sphere"]), n_vertices(meshes["bumpy"])
    loaded = read_correspondence(output, source_vertices=n_source, target_vertices=n_target)
    assert loaded.source_to_target.shape == (n_source,)
    assert loaded.header["source"] == "sphere.off"
    assert loaded.header["target"] == "bumpy shape.off"
    assert loaded.header["direction"] == "source_to_target"


def test_matcher_options_from_the_command_line():
    from matcher.cli import build_parser, matcher_options

    parse = build_parser().parse_args
    assert matcher_options(parse(["match", "a.off", "b.off", "-o", "m.txt"])) == {}
    options = matcher_options(parse(["match", "a.off", "b.off", "-o", "m.txt", "--no-wks-check", "--no-refine", "--k", "20",
                                     "--k-init", "12", "--feature-weight", "0.5", "--no-fuse"]))
    assert options == {"wks_check": False, "refine": False, "k": 20, "k_init": 12, "feature_weight": 0.5, "fuse": False}
    assert matcher_options(parse(["match", "a.off", "b.off", "-o", "m.txt", "--fast"])) == {"fast": True}
    assert matcher_options(parse(["match", "a.off", "b.off", "-o", "m.txt", "--hard-maps"])) == {"soft_maps": False}
    for bad in ("-1", "nan", "inf", "heavy"):
        with pytest.raises(SystemExit):
            parse(["match", "a.off", "b.off", "-o", "m.txt", "--feature-weight", bad])


@pytest.mark.parametrize("name, fmt", [("out.npy", None), ("out.mat", None), ("out.bin", "map")])
def test_match_other_formats(meshes, tmp_path, name, fmt):
    output = tmp_path / name
    extra = ["--format", fmt] if fmt else []
    assert run_cli("match", meshes["bumpy"], meshes["sphere"], "-o", output, *FAST, *extra) == 0
    loaded = read_correspondence(output, fmt=fmt, source_vertices=n_vertices(meshes["bumpy"]),
                                 target_vertices=n_vertices(meshes["sphere"]))
    assert len(loaded.source_to_target) == n_vertices(meshes["bumpy"])
    if output.suffix == ".mat":
        assert loaded.C is not None and loaded.Q is not None


def test_match_refuses_to_overwrite_without_force(meshes, tmp_path, capsys):
    output = tmp_path / "map.txt"
    output.write_text("precious\n")
    assert run_cli("match", meshes["sphere"], meshes["bumpy"], "-o", output, *FAST) == 2
    assert "already exists (use --force" in capsys.readouterr().err
    assert output.read_text() == "precious\n"
    assert run_cli("match", meshes["sphere"], meshes["bumpy"], "-o", output, *FAST, "--force") == 0
    assert len(read_correspondence(output).source_to_target) == n_vertices(meshes["sphere"])


def test_match_bad_inputs_give_one_error_line(meshes, tmp_path, capsys):
    cases = [
        (meshes["sphere"], meshes["broken"], tmp_path / "a.txt", "broken.off"),
        (meshes["sphere"], meshes["bumpy"], tmp_path / "a.csv", "cannot tell the correspondence format"),
        (meshes["sphere"], meshes["bumpy"], tmp_path / "no" / "a.txt", "does not exist"),
    ]
    for source, target, output, expected in cases:
        assert run_cli("match", source, target, "-o", output, *FAST) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("corrview: error: ") and expected in err, err


# ----------------------------------------------------------------------------- batch


def test_batch_skips_a_bad_pair_and_writes_the_others(meshes, tmp_path, capsys):
    folder = meshes["sphere"].parent
    pairs = folder / "pairs.txt"
    pairs.write_text(
        "# source target\n"
        "sphere.off 'bumpy shape.off'\n"
        "\n"
        "sphere.off missing.off\n"
        f'"bumpy shape.off" {meshes["sphere"]}\n'
    )
    out_dir = tmp_path / "maps"
    assert run_cli("batch", pairs, "-o", out_dir, *FAST) == 1
    err = capsys.readouterr().err
    assert "line 4" in err and "missing.off" in err and "Traceback" not in err
    forward, backward = out_dir / "sphere__bumpy shape.txt", out_dir / "bumpy shape__sphere.txt"
    assert sorted(p.name for p in out_dir.iterdir()) == sorted([forward.name, backward.name, "summary.csv"])
    assert len(read_correspondence(forward).source_to_target) == n_vertices(meshes["sphere"])
    assert len(read_correspondence(backward).source_to_target) == n_vertices(meshes["bumpy"])

    pairs.write_text("sphere.off 'bumpy shape.off'\n")
    before = forward.stat().st_mtime_ns
    assert run_cli("batch", pairs, "-o", out_dir, "--features", "descriptors", "--k", "30") == 0
    captured = capsys.readouterr()
    assert "skipped" in captured.err and "1 skipped" in captured.out
    assert forward.stat().st_mtime_ns == before


def test_batch_malformed_pairs_file(meshes, tmp_path, capsys):
    pairs = tmp_path / "pairs.txt"
    pairs.write_text("a.off b.off\nonly_one.off\n'unclosed.off b.off\n")
    assert run_cli("batch", pairs, "-o", tmp_path / "maps", *FAST) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "line 2: expected two mesh paths, found 1" in err and "line 3" in err
    assert not (tmp_path / "maps").exists()


# ----------------------------------------------------------------------------- info and registration


def test_info_good_and_bad_mesh(meshes, capsys):
    assert run_cli("info", meshes["sphere"]) == 0
    assert "642" in capsys.readouterr().out
    assert run_cli("info", meshes["broken"]) == 2
    assert capsys.readouterr().out.strip()


def test_optional_commands_are_registered_when_available():
    commands = cli.build_parser()._subparsers._group_actions[0].choices
    assert {"match", "batch", "info"} <= set(commands)
    for command, module in (("train", "matcher.learning.training"), ("evaluate", "matcher.benchmark.evaluation")):
        assert (command in commands) == (importlib.util.find_spec(module) is not None)


def test_building_the_parser_imports_no_heavy_modules():
    heavy = ("torch", "matplotlib", "PySide6", "pyvista", "vtk")
    code = f"import sys, main; main.build_parser(); print(sorted(set({heavy!r}) & set(sys.modules)))"
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_train_and_evaluate_parse_without_importing_their_library_modules(capsys):
    code = ("import sys; from matcher import cli; "
            "args = cli.build_parser().parse_args(['train', '--out', 'run', '--steps', '3']); "
            "print(args.func.__module__, args.steps, args.export_path, "
            "sorted({'torch', 'matplotlib', 'matcher.learning.training', 'matcher.benchmark.evaluation'} "
            "& set(sys.modules)))")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["matcher.cli.train", "3", "None", "[]"]
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["train", "--steps", "3"])
    assert capsys.readouterr().err.splitlines()[-1] == (
        "corrview train: error: the following arguments are required: --out")
    args = cli.build_parser().parse_args(["evaluate", "--dataset", "FAUST_r", "--fast", "--k", "40"])
    assert cli.matcher_options(args) == {"fast": True, "k": 40}


# ----------------------------------------------------------------------------- the match options, declared once


def test_every_match_options_field_is_on_the_command_line_or_listed_as_not():
    import dataclasses

    from matcher import MatchOptions
    from matcher.cli.options import MATCH_OPTIONS, NOT_ON_COMMAND_LINE, check_against

    check_against(MatchOptions)
    exposed = [option.field for option in MATCH_OPTIONS]
    assert sorted(exposed + list(NOT_ON_COMMAND_LINE)) == sorted(field.name for field in dataclasses.fields(MatchOptions))

    def like_match_options(**changed):
        """A dataclass with MatchOptions' fields and defaults, `changed` ones replaced or added."""
        defaults = {field.name: field.default for field in dataclasses.fields(MatchOptions)} | changed
        return dataclasses.make_dataclass("Options", [(name, object, dataclasses.field(default=value))
                                                      for name, value in defaults.items()])

    check_against(like_match_options())
    with pytest.raises(RuntimeError, match="neither on the command line nor in NOT_ON_COMMAND_LINE: new_knob"):
        check_against(like_match_options(new_knob=3))
    with pytest.raises(RuntimeError, match="--no-fuse turns fuse off, but its default is False"):
        check_against(like_match_options(fuse=False))


ALL_MATCH_FLAGS = ["--fast", "--no-refine", "--features", "descriptors", "--recovery", "c", "--adapt", "2",
                   "--weights", "w.pt", "--k", "60", "--k-init", "20", "--feature-weight", "1.5", "--no-wks-check",
                   "--no-fuse", "--hard-maps", "--device", "cpu"]
ALL_MATCH_OPTIONS = {"fast": True, "refine": False, "features": "descriptors", "recovery": "c", "adapt_steps": 2,
                     "weights": "w.pt", "k": 60, "k_init": 20, "feature_weight": 1.5, "wks_check": False,
                     "fuse": False, "soft_maps": False, "device": "cpu"}


@pytest.mark.parametrize("command", [["match", "a.off", "b.off", "-o", "m.txt"], ["batch", "pairs.txt", "-o", "out"],
                                     ["evaluate", "--dataset", "FAUST_r"],
                                     ["render", "a.off", "b.off", "-o", "f.png"]])
def test_match_batch_evaluate_and_render_take_every_match_option(command):
    import main

    parse = main.build_parser().parse_args
    assert cli.matcher_options(parse(command)) == {}
    assert cli.matcher_options(parse(command + ALL_MATCH_FLAGS)) == ALL_MATCH_OPTIONS
    assert set(ALL_MATCH_OPTIONS) == {option.field for option in cli.options.MATCH_OPTIONS}


def test_the_library_does_not_import_its_command_line():
    code = ("import sys, matcher.benchmark.evaluation, matcher.learning.training, matcher.pipeline; "
            "print(sorted(name for name in sys.modules if name == 'app' or name.startswith(('matcher.cli', 'app.'))))")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_batch_lists_the_maps_the_confidence_verdict_calls_unreliable(meshes, tmp_path, capsys, monkeypatch):
    import dataclasses

    from matcher.cli import commands
    from matcher.spectral.confidence import assess

    real = commands.match_collecting_warnings

    def with_a_doubtful_second_pair(source, target, **kwargs):
        correspondence, messages = real(source, target, **kwargs)
        # the second pair as if its round trips had landed far from their start, the first as a good map
        doubtful = source.name.startswith("bumpy")
        verdict = assess(0.5, 1.0, 1.0, 0.0) if doubtful else assess(0.0, 1.0, 1.0, 0.0)
        return dataclasses.replace(correspondence, confidence=verdict), messages

    monkeypatch.setattr(commands, "match_collecting_warnings", with_a_doubtful_second_pair)
    pairs = meshes["sphere"].parent / "pairs_confidence.txt"
    pairs.write_text("sphere.off 'bumpy shape.off'\n'bumpy shape.off' sphere.off\n")
    # --workers 1: the pairs in this process, where the patched match runs
    assert run_cli("batch", pairs, "-o", tmp_path / "maps", "--quiet", "--workers", "1", *FAST) == 0
    out = capsys.readouterr().out
    assert "1 map(s) probably wrong in places" in out and "bumpy shape.off -> sphere.off" in out
    assert "sphere.off -> bumpy shape.off" not in out
