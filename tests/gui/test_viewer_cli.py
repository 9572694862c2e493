"""The ``render`` and ``view`` sub-commands: off-screen figures without a display and without Qt."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app import cli

ROOT = Path(__file__).resolve().parents[2]

RENDER_SCRIPT = """
import argparse, sys
from app import cli
parser = argparse.ArgumentParser(prog="corrview")
cli.register(parser.add_subparsers(dest="command", required=True))
args = parser.parse_args(sys.argv[1:])
code = args.func(args)
assert "PySide6" not in sys.modules, "render imported Qt"
assert "--map" not in sys.argv or "torch" not in sys.modules, "render imported the matcher to draw a given map"
sys.exit(code)
"""


def run_render(*arguments, display: bool = False) -> subprocess.CompletedProcess:
    """Run ``render`` in a fresh interpreter; without `display` the X display is removed from its environment."""
    environment = dict(os.environ, PYTHONPATH=str(ROOT))
    if not display:
        environment.pop("DISPLAY", None)
    return subprocess.run([sys.executable, "-c", RENDER_SCRIPT, "render", *map(str, arguments)], cwd=ROOT,
                          env=environment, capture_output=True, text=True, timeout=600)


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="corrview")
    cli.register(parser.add_subparsers(dest="command", required=True))
    return parser


@pytest.fixture(scope="module")
def identity_map(torus_files, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("maps") / "identity.txt"
    path.write_text("\n".join(str(i) for i in range(1536)) + "\n")
    return path


@pytest.mark.parametrize("mode", ["color", "error", "flips", "confidence"])
def test_render_without_display_or_qt(torus_files, identity_map, tmp_path, mode):
    output = tmp_path / f"{mode}.png"
    result = run_render(torus_files["source"], torus_files["target"], "--map", identity_map, "--gt",
                        torus_files["source_vts"], torus_files["target_vts"], "--mode", mode, "--size", "640x320",
                        "-o", output)
    assert result.returncode == 0, result.stderr
    assert "mean error 0.00" in result.stdout and "flipped area" in result.stdout
    image = np.asarray(Image.open(output))
    assert image.shape[:2] == (320, 640) and image.std() > 10
    if mode == "color":
        assert len(np.unique(image[:, 320:].reshape(-1, image.shape[2]), axis=0)) > 500


def test_render_matches_when_no_map_is_given(torus_files, torus_correspondence, tmp_path):
    output = tmp_path / "matched.png"
    result = run_render(torus_files["source"], torus_files["target"], "--features", "descriptors", "--no-refine",
                        "--mode", "texture", "--size", "400x200", "-o", output)
    assert result.returncode == 0, result.stderr
    assert "[  0%] loading meshes" in result.stderr and output.is_file()


def test_render_reports_bad_input(torus_files, identity_map, tmp_path):
    broken = tmp_path / "broken.off"
    broken.write_text("OFF\n1 0 0\n0 0 0\n")
    result = run_render(broken, torus_files["target"], "--map", identity_map, "-o", tmp_path / "x.png")
    assert result.returncode == 2 and result.stderr.startswith("corrview: error: broken.off")
    result = run_render(torus_files["source"], torus_files["target"], "--map", identity_map, "--mode", "error",
                        "-o", tmp_path / "x.png")
    assert result.returncode == 2 and "--gt" in result.stderr
    result = run_render(torus_files["source"], torus_files["target"], "--map", identity_map,
                        "-o", tmp_path / "x.jpg")
    assert result.returncode == 2 and "PNG" in result.stderr


def test_arguments():
    args = parser().parse_args(["view", "a.off", "b.off", "--map", "m.txt", "--gt", "a.vts", "b.vts",
                                "--sym", "a.sym.vts"])
    assert (args.source, args.map, args.gt, args.sym) == ("a.off", "m.txt", ["a.vts", "b.vts"], "a.sym.vts")
    args = parser().parse_args(["render", "a.off", "b.off", "--size", "800x400", "-o", "f.png"])
    assert args.size == (800, 400) and args.mode == "color"
    with pytest.raises(SystemExit):
        parser().parse_args(["render", "a.off", "b.off", "--size", "800", "-o", "f.png"])
    missing = parser().parse_args(["view", "missing_a.off", "missing_b.off"])
    assert missing.func(missing) == 2, "missing files are refused before any window opens"


def test_render_takes_the_match_options_but_not_beside_a_map(torus_files, identity_map, tmp_path, capsys):
    args = parser().parse_args(["render", "a.off", "b.off", "-o", "f.png", "--fast", "--recovery", "c", "--k", "40"])
    assert cli.matcher_options(args) == {"fast": True, "recovery": "c", "k": 40}
    args = parser().parse_args(["render", str(torus_files["source"]), str(torus_files["target"]), "--map",
                                str(identity_map), "--no-wks-check", "--k", "40", "-o", str(tmp_path / "x.png")])
    assert args.func(args) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1
    assert "--k, --no-wks-check: match options apply only when the pair is matched, not with --map" in error
    assert not (tmp_path / "x.png").exists()


def test_render_matches_with_landmarks(torus_files, identity_map, tmp_path, capsys):
    landmarks = tmp_path / "torus_landmarks.txt"
    landmarks.write_text("# corrview landmarks\n0 0\n700 700\n")
    pair = [str(torus_files["source"]), str(torus_files["target"])]
    args = parser().parse_args(["render", *pair, "--landmarks", str(landmarks), "--map", str(identity_map),
                                "-o", str(tmp_path / "x.png")])
    assert args.func(args) == 2
    assert "--landmarks: landmarks apply only when the pair is matched" in capsys.readouterr().err
    bad = tmp_path / "bad_landmarks.txt"
    bad.write_text("0 0\n5 99999\n")
    args = parser().parse_args(["render", *pair, "--landmarks", str(bad), "-o", str(tmp_path / "x.png")])
    assert args.func(args) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "bad_landmarks.txt: line 2: target vertex 99999 is out of range" in error
    args = parser().parse_args(["render", *pair, "--landmarks", str(landmarks), "--features", "descriptors",
                                "--no-refine", "--mode", "confidence", "-o", str(tmp_path / "matched.png")])
    assert args.func(args) == 0 and (tmp_path / "matched.png").is_file()
