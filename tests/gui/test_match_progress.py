"""Long matches in the viewer: the match in a child process that a cancel ends in any stage, the maps the same as
in-process, progress text with the seconds and an estimate, and a "Cancelling" status that stays."""
from __future__ import annotations

import dataclasses
import itertools
import threading
import time

import numpy as np
import pytest

from app.jobs import STARTING_STAGE, estimated_seconds
from app.match_process import MatchFailed, MatchProcess
from app.state import Side
from matcher import MatchCancelled

pytest.importorskip("pytestqt")

STUCK_STAGE = "a stage that never polls"


def _serve_stuck(connection) -> None:
    """A child that reports one stage and then computes without ever looking up (like a long factorisation)."""
    connection.send(("ready",))
    connection.recv()
    connection.send(("progress", STUCK_STAGE, 0.3))
    time.sleep(600)


def _serve_failing(connection) -> None:
    connection.send(("ready",))
    connection.recv()
    connection.send(("failed", "ValueError: the target has no faces"))
    connection.recv()


@dataclasses.dataclass
class Answer:
    """What `_serve_counting` returns: the request's meshes and how many requests the child has answered."""

    source: object
    target: object
    count: int


def _serve_counting(connection) -> None:
    connection.send(("ready",))
    for count in itertools.count(1):
        source, target, _options = connection.recv()
        connection.send(("progress", "counting", 0.5))
        connection.send(("finished", Answer(source, target, count)))


def _in_thread(function):
    """Run ``function()`` in a thread; (thread, outcome list) - the outcome is its result or exception."""
    outcome = []

    def run():
        try:
            outcome.append(function())
        except BaseException as error:  # handed to the test
            outcome.append(error)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, outcome


def test_cancel_ends_a_stage_that_never_polls(torus_correspondence):
    process = MatchProcess(serve=_serve_stuck)
    stages, stop = [], threading.Event()

    def progress(stage, _fraction):
        stages.append(stage)
        stop.set()   # cancel as soon as the stuck stage is reported

    thread, outcome = _in_thread(lambda: process.match(torus_correspondence.source, torus_correspondence.target, {},
                                                       progress=progress, should_stop=stop.is_set))
    thread.join(60)   # the child sleeps 600 s: only terminating it ends the call
    assert not thread.is_alive(), "the cancel did not end the child"
    assert stages == [STUCK_STAGE] and isinstance(outcome[0], MatchCancelled)
    assert not process.running


def test_one_child_serves_match_after_match(torus_correspondence):
    process = MatchProcess(serve=_serve_counting)
    source, target = torus_correspondence.source, torus_correspondence.target
    try:
        counts = []
        for _ in range(2):   # the child kept from the first match is ready at once: the request must still go out
            thread, outcome = _in_thread(lambda: process.match(source, target, {}))
            thread.join(60)
            assert not thread.is_alive(), "the match was never sent to the waiting child"
            assert outcome[0].source is source
            counts.append(outcome[0].count)
        assert counts == [1, 2]
    finally:
        process.stop()


def test_a_failure_in_the_child_is_one_line_and_the_child_serves_on(torus_correspondence):
    process = MatchProcess(serve=_serve_failing)
    try:
        with pytest.raises(MatchFailed, match="^ValueError: the target has no faces$"):
            process.match(torus_correspondence.source, torus_correspondence.target, {})
        assert process.running
    finally:
        process.stop()
    assert not process.running


def test_estimate_grows_with_the_meshes_and_proxies_bound_it():
    five, twenty, eighty = estimated_seconds(5000, 4800), estimated_seconds(20_000, 20_000), estimated_seconds(
        80_000, 80_000)
    assert 2 < five < 6 and 20 < twenty < 40 and five < eighty < twenty + 40
    assert estimated_seconds(5000, 4800, fast=True) < five


def test_window_match_in_the_child_gives_the_in_process_maps(window, torus_correspondence, qtbot, tmp_path,
                                                             monkeypatch):
    from app import map_cache
    from matcher import match

    monkeypatch.setenv("CORRVIEW_CACHE", str(tmp_path))

    window.state.set_mesh(Side.SOURCE, torus_correspondence.source)
    window.state.set_mesh(Side.TARGET, torus_correspondence.target)
    texts = []
    with qtbot.waitSignal(window.match_completed, timeout=240_000) as finished:
        window.start_match()
        assert window.match_job.process is not None, "the window matches in a child process"
        qtbot.waitUntil(lambda: window.match_job.stage not in (STARTING_STAGE, ""), timeout=120_000)
        window._tick_progress()
        texts.append((window.match_job.stage, window.progress_bar.format()))
    correspondence = finished.args[0]
    assert correspondence.source is torus_correspondence.source, "the result refers to the window's meshes"
    assert window.state.correspondence is correspondence
    here = match(torus_correspondence.source, torus_correspondence.target, **window.match_job.options)
    assert np.array_equal(here.source_to_target, correspondence.source_to_target)
    assert np.array_equal(here.target_to_source, correspondence.target_to_source)
    assert [record.orientation for record in correspondence.trace.candidates] == pytest.approx(
        [record.orientation for record in here.trace.candidates])
    kept = map_cache.recall(correspondence.source, correspondence.target, window.match_job.options)
    assert kept is not None and np.array_equal(kept[0], correspondence.source_to_target), "the map is kept"
    stage, text = texts[0]
    assert text.startswith(f"{stage} %p% - ") and " s here, " in text and " s in all (" in text and "expected" in text


def test_cancelling_status_stays_until_the_match_ends(window, torus_correspondence, qtbot):
    window.state.set_mesh(Side.SOURCE, torus_correspondence.source)
    window.state.set_mesh(Side.TARGET, torus_correspondence.target)
    window.match_job.process.start()
    qtbot.waitUntil(lambda: window.match_job.process.running, timeout=10_000)
    with qtbot.waitSignal(window.match_ended, timeout=120_000) as ended:
        window.start_match()
        child = window.match_job.process._process
        window.cancel_match()
        assert window.last_message == "Cancelling the match..."
        window._tick_progress()
        assert window.progress_bar.format().startswith("cancelling (")
        window.match_job.progress.emit("features", 0.5)   # a late progress report does not hide it
        assert window.last_message == "Cancelling the match..." and not window.cancel_button.isEnabled()
    assert ended.args == ["cancelled"] and window.last_message == "Match cancelled"
    assert not child.is_alive(), "the cancelled match's child process was ended"
    assert not window.state.has_map and window.match_action.isEnabled()
    assert not window.progress_timer.isActive()


def test_the_eigensolvers_poll_should_stop_without_changing_the_operators(torus_correspondence):
    """What the viewer's in-process mode and library callers get: the eigensolvers look at ``should_stop`` before
    every solve, and polling changes nothing."""
    from matcher.geometry.operators import compute_operators

    mesh = torus_correspondence.source
    polls = []

    def stop_at_the_tenth_poll() -> bool:
        polls.append(1)
        return len(polls) >= 10

    with pytest.raises(MatchCancelled, match="spectral operators"):
        compute_operators(mesh.vertices, mesh.faces, use_cache=False, should_stop=stop_at_the_tenth_poll)
    assert len(polls) == 10, "stopped at the first True, inside the Laplace-Beltrami eigensolve"
    plain = compute_operators(mesh.vertices, mesh.faces, use_cache=False)
    polled = compute_operators(mesh.vertices, mesh.faces, use_cache=False, should_stop=lambda: False)
    for name in ("evals", "evecs", "conn_evals", "conn_evecs"):
        assert np.array_equal(getattr(plain, name), getattr(polled, name)), name


def test_closing_the_window_during_a_match_leaves_no_child_process(qtbot, settings, torus_correspondence):
    from app.main_window import MainWindow

    window = MainWindow(settings=settings)
    qtbot.addWidget(window)
    window.show()
    window.state.set_mesh(Side.SOURCE, torus_correspondence.source)
    window.state.set_mesh(Side.TARGET, torus_correspondence.target)
    with qtbot.waitSignal(window.match_ended, timeout=60_000) as ended:
        window.start_match()
        qtbot.waitUntil(lambda: window.match_job.process.running, timeout=10_000)
        window.close()
    assert ended.args == ["cancelled"]
    qtbot.wait(200)
    assert not window.match_job.process.running, "no fresh child is started for a closed window"


def test_where_no_process_starts_the_match_runs_in_the_worker_thread(torus_correspondence, qtbot, monkeypatch):
    from app.match_process import MatchProcessError
    from app.worker import MatchWorker

    process = MatchProcess()

    def cannot_start():
        raise MatchProcessError("cannot start the matching process (OSError: no processes here)")

    monkeypatch.setattr(process, "start", cannot_start)
    worker = MatchWorker(torus_correspondence.source, torus_correspondence.target,
                         dict(features="descriptors", refine=False), process)
    finished = []
    worker.signals.finished.connect(finished.append)
    worker.signals.failed.connect(finished.append)
    worker.run()
    qtbot.waitUntil(lambda: bool(finished), timeout=60_000)
    assert worker.process is None and finished[0].source is torus_correspondence.source
    assert np.array_equal(finished[0].source_to_target, torus_correspondence.source_to_target)
