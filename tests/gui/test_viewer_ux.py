"""``view`` opening what it is told (a map is never matched over, a batch summary row opens with its map), display
options that would be slow on a large mesh switched off, the window drawn before a mesh loads."""
from __future__ import annotations

import csv

import pytest

from app import cli
from app.state import Side
from matcher.cli.batch import SUMMARY_COLUMNS

pytest.importorskip("pytestqt")


def view_arguments(*arguments):
    import argparse

    parser = argparse.ArgumentParser(prog="corrview")
    cli.register(parser.add_subparsers(dest="command", required=True))
    return cli.resolve_view_arguments(parser.parse_args(["view", *map(str, arguments)]))


@pytest.fixture
def identity_map(tmp_path):
    path = tmp_path / "identity.txt"
    path.write_text("\n".join(str(i) for i in range(1536)) + "\n")
    return path


def write_summary(folder, torus_files, rows):
    """summary.csv in ``folder`` with (map name, status, inconsistency) rows of the torus pair."""
    path = folder / "summary.csv"
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, SUMMARY_COLUMNS)
        writer.writeheader()
        for name, status, inconsistency in rows:
            writer.writerow(dict.fromkeys(SUMMARY_COLUMNS, "") | {
                "pair": f"torus.off -> bent_torus.off ({name})", "source": str(torus_files["source"]),
                "target": str(torus_files["target"]), "map": name, "status": status,
                "inconsistency": inconsistency, "error": "" if status == "ok" else "MeshError: broken"})
    return path


def test_view_with_a_map_never_matches_even_when_the_map_is_refused(window, torus_files, tmp_path):
    wrong = tmp_path / "short.txt"
    wrong.write_text("0\n1\n2\n")
    args = view_arguments(torus_files["source"], torus_files["target"], "--map", wrong)
    cli._open_from_args(window, args)
    assert window.state.has_pair and not window.state.has_map
    assert not window.is_matching, "a --map that could not be read is reported, not matched over"
    assert "short.txt" in window.last_message


def test_view_says_that_it_matches_and_no_match_opens_only(window, torus_files, qtbot):
    cli._open_from_args(window, view_arguments(torus_files["source"], torus_files["target"], "--no-match"))
    assert window.state.has_pair and not window.is_matching
    with qtbot.waitSignal(window.match_ended, timeout=120_000):
        cli._open_from_args(window, view_arguments(torus_files["source"], torus_files["target"]))
        assert window.is_matching
        assert window.last_message.startswith("Matching torus.off -> bent_torus.off (no --map given; view "
                                              "--no-match opens a pair without matching)")
        window.cancel_match()


def test_view_refuses_contradicting_arguments(torus_files, identity_map, tmp_path):
    pair = (torus_files["source"], torus_files["target"])
    for arguments, message in [((*pair, "--map", identity_map, "--no-match"), "--no-match"),
                               ((*pair, "--row", 2), "--row chooses a row of --summary"),
                               ((torus_files["source"],), "name SOURCE and TARGET"),
                               ((*pair, "--summary", tmp_path / "summary.csv"), "leave out SOURCE")]:
        with pytest.raises(ValueError, match=message):
            view_arguments(*arguments)


def test_summary_row_opens_the_worst_pair_or_the_row_asked(window, torus_files, identity_map, tmp_path):
    identity_map.rename(tmp_path / "b.txt")
    (tmp_path / "a.txt").write_text((tmp_path / "b.txt").read_text())
    summary = write_summary(tmp_path, torus_files, [("a.txt", "ok", "0.01000"), ("b.txt", "ok", "0.31000"),
                                                    ("c.txt", "failed", "")])
    worst = cli.summary_row(summary)
    assert (worst.number, worst.map, worst.inconsistency) == (2, tmp_path / "b.txt", 0.31)
    assert cli.summary_row(summary, 1).map == tmp_path / "a.txt"
    with pytest.raises(ValueError, match="--row 3: that pair failed in the batch .MeshError: broken."):
        cli.summary_row(summary, 3)
    with pytest.raises(ValueError, match="--row 4: .* has rows 1 to 3"):
        cli.summary_row(summary, 4)
    other = tmp_path / "other.csv"
    other.write_text("name,value\nx,1\n")
    with pytest.raises(ValueError, match="not a batch summary"):
        cli.summary_row(other)
    args = view_arguments("--summary", summary)
    assert (args.source, args.map) == (torus_files["source"], tmp_path / "b.txt")
    cli._open_from_args(window, args)
    assert window.state.has_map and not window.is_matching
    assert window.last_message == ("Opened row 2 of the summary: torus.off -> bent_torus.off (b.txt), round-trip "
                                   "inconsistency 0.310")


def test_geodesic_error_left_on_is_switched_off_for_a_large_target(window, torus_files, monkeypatch):
    from app import main_window

    monkeypatch.setattr(main_window, "GEODESIC_AUTO_LIMIT", 1000)   # the torus (1536 vertices) counts as large
    window.set_geodesic_error(True)
    assert window.state.use_geodesic_error
    window.open_mesh(Side.SOURCE, torus_files["source"])
    window.open_mesh(Side.TARGET, torus_files["target"])
    assert not window.state.use_geodesic_error and not window.geodesic_box.isChecked()
    assert window.geodesic_worker is None, "no heat-method computation was started"
    assert window.last_message.startswith("Opened target bent_torus.off: 1536 vertices")
    assert "errors are Euclidean: geodesic error, left on, would take minutes on 1536 vertices" in window.last_message
    window.set_geodesic_error(True)   # asked for again with the large mesh loaded: honoured
    assert window.state.use_geodesic_error


def test_geodesic_error_stays_on_for_a_small_target(window, torus_files):
    window.set_geodesic_error(True)
    window.open_mesh(Side.TARGET, torus_files["target"])
    assert window.state.use_geodesic_error and window.geodesic_box.isChecked()
    assert "Euclidean" not in window.last_message
