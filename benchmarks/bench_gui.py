"""Viewer responsiveness: app start, mesh open -> first draw (5k, 60k and 200k vertices), pick -> highlight latency,
and the latency of Cancel in each stage of a match.

    xvfb-run -a -s "-screen 0 1280x1024x24" .venv/bin/python benchmarks/bench_gui.py [--skip-cancel|--only-cancel]
        [--in-process] [--sizes N,N,...] [--only-open]

(re-runs itself under xvfb-run when there is no display). Targets: start <= 3 s, 5k open <= 1 s, pick <= 50 ms,
cancel <= 1 s in every stage. Uses the bundled creature sample (5000 vertices) when present, else a 5000-vertex
torus. The 60k and 200k meshes are the sample pair refined in memory (midpoint subdivision, then quadric decimation
to the size; written to a temporary folder; ``--sizes`` other vertex counts, e.g. 1000000 for the issue's 1M target of
<= 5 s; ``--only-open`` measures nothing else). Cancel: the 60k pair (matched through proxies, so every stage of the
proxy path runs) is matched once per stage with an empty disk cache, and Cancel is pressed CANCEL_INTO_STAGE_S
after the stage is reported; the latency is the time from Cancel to the window's "cancelled" (``--in-process``:
the match in the window's thread pool instead of its child process, for comparison).
"""
from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

START_TARGET_S, OPEN_TARGET_S, PICK_TARGET_S, CANCEL_TARGET_S = 3.0, 1.0, 0.050, 1.0
PICK_REPEATS = 20
LARGE_SIZES = (60_000, 200_000)
CANCEL_INTO_STAGE_S = 0.3
CANCEL_PAIR_VERTICES = 60_000


def _ensure_display() -> None:
    os.environ["QT_QPA_PLATFORM"] = "xcb"   # a QtInteractor renders black on the offscreen platform
    if os.environ.get("DISPLAY"):
        return
    runner = shutil.which("xvfb-run")
    if runner is None:
        sys.exit("bench_gui: no X display and no xvfb-run; install Xvfb or run on a desktop")
    os.execvp(runner, [runner, "-a", "-s", "-screen 0 1280x1024x24", sys.executable, *sys.argv])


def _child_start(parent_clock: float) -> None:
    """Child process: import, build and show the window, render once, report seconds since the parent's clock."""
    from PySide6 import QtCore, QtWidgets

    from app.main_window import MainWindow

    application = QtWidgets.QApplication([sys.argv[0]])
    settings = QtCore.QSettings(str(Path(tempfile.mkdtemp()) / "bench.ini"), QtCore.QSettings.Format.IniFormat)
    window = MainWindow(settings=settings)
    window.show()
    application.processEvents()
    for view in window.views.values():
        view.plotter.ren_win.Render()
    print(f"{time.time() - parent_clock:.3f}")
    window.close()


def measure_start() -> float:
    clock = time.time()
    result = subprocess.run([sys.executable, __file__, "--child-start", repr(clock)], capture_output=True, text=True,
                            check=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    return float(result.stdout.strip().splitlines()[-1])


def _mesh_files(folder: Path) -> tuple[Path, Path]:
    samples = ROOT / "resources" / "samples"
    pair = samples / "creature_a.off", samples / "creature_b.off"
    if all(path.is_file() for path in pair):
        return pair
    import numpy as np
    import trimesh

    torus = trimesh.creation.torus(1.0, 0.35, major_sections=100, minor_sections=50)
    bent = torus.vertices * [1.2, 1.0, 1.0] + [0.0, 0.0, 0.0]
    bent[:, 2] += 0.2 * np.sin(2.0 * bent[:, 0])
    paths = folder / "torus_a.off", folder / "torus_b.off"
    for path, vertices in zip(paths, (torus.vertices, bent)):
        trimesh.Trimesh(vertices, torus.faces, process=False).export(path)
    return paths


def refined_mesh(path: Path, folder: Path, vertices: int) -> Path:
    """``path``'s mesh subdivided by midpoints until it has at least ``vertices`` vertices, then decimated to about
    that many (fast-simplification); written as OFF in ``folder``."""
    import fast_simplification
    import numpy as np
    import trimesh

    mesh = trimesh.load(path, process=False)
    points, faces = mesh.vertices, mesh.faces
    while len(points) < vertices:
        points, faces = trimesh.remesh.subdivide(points, faces)
    if len(points) > 1.05 * vertices:
        points, faces = fast_simplification.simplify(points.astype(np.float32), faces.astype(np.int32),
                                                     target_reduction=1.0 - vertices / len(points))
    out = folder / f"{path.stem}_{vertices // 1000}k.off"
    trimesh.Trimesh(points, faces, process=False).export(out)
    return out


def _bench_window(folder: Path):
    from PySide6 import QtCore

    from app.main_window import MainWindow

    settings = QtCore.QSettings(str(folder / f"bench{time.perf_counter_ns()}.ini"), QtCore.QSettings.Format.IniFormat)
    window = MainWindow(settings=settings)
    window.resize(1280, 760)
    window.show()
    return window


def measure_first_draw(paths: list[Path]) -> list[tuple[int, float, float]]:
    """For each mesh file: (vertices, seconds from File > Open to the first frame showing it with an empty disk
    cache, the same with the cache filled by the first open), each in a fresh window."""
    from PySide6 import QtWidgets

    from app.state import Side

    application = QtWidgets.QApplication.instance() or QtWidgets.QApplication([sys.argv[0]])
    results = []
    for path in paths:
        timings = []
        os.environ["CORRVIEW_CACHE"] = tempfile.mkdtemp(prefix="bench_gui_cache_")
        for _ in range(2):
            window = _bench_window(path.parent)
            window.when_drawn(lambda: None)
            deadline = time.perf_counter() + 5
            while not window.windowHandle().isExposed() and time.perf_counter() < deadline:
                application.processEvents()
            view = window.views[Side.SOURCE]
            frames = [0]
            view.plotter.ren_win.AddObserver("EndEvent", lambda *_, count=frames: count.__setitem__(0, count[0] + 1))
            started = time.perf_counter()
            window.open_mesh(Side.SOURCE, path)
            while not frames[0] and time.perf_counter() - started < 120:
                application.processEvents()
            timings.append(time.perf_counter() - started)
            vertices = len(window.state.source.input_vertices)
            window.close()
        results.append((vertices, timings[0], timings[1]))
    return results


def measure_cancel(source: Path, target: Path, in_process: bool) -> list[tuple[str, float, str]]:
    """Cancel latency per stage of a match of ``source`` -> ``target``: [(stage, seconds from Cancel to
    'cancelled', what ended the run)], one fresh match (empty disk cache) per stage, in the order of a full match."""
    from PySide6 import QtWidgets

    from app.state import Side

    application = QtWidgets.QApplication.instance() or QtWidgets.QApplication([sys.argv[0]])
    os.environ["CORRVIEW_CACHE"] = tempfile.mkdtemp(prefix="bench_gui_cache_")
    window = _bench_window(source.parent)
    if in_process:
        window.match_job.process.stop()
        window.match_job.process = None
    window.open_mesh(Side.SOURCE, source)
    window.open_mesh(Side.TARGET, target)
    ended, stages = [], []
    window.match_ended.connect(ended.append)
    window.match_job.progress.connect(lambda stage, _fraction: stages.append((stage, time.perf_counter())))

    def run(cancel_in: str | None) -> tuple[float, str]:
        ended.clear()
        stages.clear()
        window.match_job.prepare()
        window.start_match()
        cancelled_at = None
        while not ended:
            application.processEvents()
            time.sleep(0.002)
            now = time.perf_counter()
            reached = [at for stage, at in stages if stage == cancel_in]
            if cancelled_at is None and reached and now - reached[0] >= CANCEL_INTO_STAGE_S:
                os.environ["CORRVIEW_CACHE"] = tempfile.mkdtemp(prefix="bench_gui_cache_")   # the next child's
                window.cancel_match()
                cancelled_at = now
        return (time.perf_counter() - cancelled_at if cancelled_at is not None else float("nan")), ended[0]

    run(None)   # a whole match: the stages in order (and a child process that has imported the matcher)
    order = list(dict.fromkeys(stage for stage, _ in stages if stage != "done"))
    results = []
    for stage in order:
        latency, outcome = run(stage)
        results.append((stage, latency, outcome))
    window.close()
    return results


def _machine_load() -> str:
    load = os.getloadavg()
    return f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} on {os.cpu_count()} cores"


def measure_open_and_pick() -> tuple[float, float, list[tuple[float, int]], float, int]:
    """(background matcher import s, open s, [(pick latency s, frames drawn)], mean frame s, n vertices)."""
    import numpy as np
    from PySide6 import QtCore, QtWidgets
    from PySide6.QtTest import QTest

    from app import coloring
    from app.main_window import MainWindow
    from app.state import Side

    application = QtWidgets.QApplication.instance() or QtWidgets.QApplication([sys.argv[0]])
    folder = Path(tempfile.mkdtemp())
    settings = QtCore.QSettings(str(folder / "bench.ini"), QtCore.QSettings.Format.IniFormat)
    window = MainWindow(settings=settings)
    window.resize(1280, 760)
    window.show()
    started = time.perf_counter()
    while not sys.modules.get("matcher.pipeline") or window.thread_pool.activeThreadCount():
        application.processEvents()
        time.sleep(0.01)
    import_seconds = time.perf_counter() - started
    source_path, target_path = _mesh_files(folder)

    started = time.perf_counter()
    window.open_mesh(Side.SOURCE, source_path)
    application.processEvents()
    open_seconds = time.perf_counter() - started
    n_vertices = len(window.state.source.input_vertices)

    window.open_mesh(Side.TARGET, target_path)
    state = window.state
    nearest = coloring.unit_area_vertices(state.target.input_vertices, state.faces(Side.TARGET))
    from scipy.spatial import cKDTree

    _, p2p = cKDTree(nearest).query(coloring.unit_area_vertices(state.source.input_vertices,
                                                                state.faces(Side.SOURCE)))
    state.set_point_map(source_to_target=np.asarray(p2p, dtype=np.int64))
    application.processEvents()

    view = window.views[Side.SOURCE]
    points, faces = view.display_points, view.faces
    to_camera = np.asarray(view.plotter.camera.position) - points
    facing = np.einsum("ij,ij->i", coloring.vertex_normals(points, faces), to_camera) > 0
    width, height = view.plotter.interactor.width(), view.plotter.interactor.height()
    def inside(vertex) -> bool:
        position = view.screen_position(vertex)
        return 20 < position.x() < width - 20 and 20 < position.y() < height - 20

    candidates = [vertex for vertex in np.flatnonzero(facing)[::37] if inside(vertex)]
    frames = [0]
    for each in window.views.values():
        each.plotter.ren_win.AddObserver("EndEvent", lambda *_: frames.__setitem__(0, frames[0] + 1))
    latencies = []
    for vertex in candidates[:PICK_REPEATS]:
        before, frames[0] = len(state.picks), 0
        started = time.perf_counter()
        QTest.mouseClick(view.plotter.interactor, QtCore.Qt.MouseButton.LeftButton,
                         QtCore.Qt.KeyboardModifier.NoModifier, view.screen_position(int(vertex)))
        application.processEvents()
        if len(state.picks) > before:
            latencies.append((time.perf_counter() - started, frames[0]))
    started = time.perf_counter()
    for _ in range(10):
        for each in window.views.values():
            each.render_now()
    frame_seconds = (time.perf_counter() - started) / 20
    window.close()
    return import_seconds, open_seconds, latencies, frame_seconds, n_vertices


def _verdict(value: float, target: float) -> str:
    return "ok" if value <= target else "SLOW"


def _large_sizes() -> tuple[int, ...]:
    """The vertex counts after ``--sizes`` (comma-separated), else LARGE_SIZES."""
    if "--sizes" not in sys.argv:
        return LARGE_SIZES
    try:
        sizes = tuple(int(size) for size in sys.argv[sys.argv.index("--sizes") + 1].split(","))
    except (IndexError, ValueError):
        sys.exit("bench_gui: --sizes needs comma-separated vertex counts, e.g. --sizes 200000,1000000")
    if not sizes or min(sizes) < 100:
        sys.exit("bench_gui: --sizes needs vertex counts of at least 100")
    return sizes


def main() -> int:
    _ensure_display()
    print(f"machine: {_machine_load()}")
    folder = Path(tempfile.mkdtemp(prefix="bench_gui_meshes_"))
    source, target = _mesh_files(folder)
    if "--only-open" in sys.argv:
        print_first_draws(source, folder)
        return 0
    if "--only-cancel" not in sys.argv:
        measure_responsiveness(source, folder)
    if "--skip-cancel" in sys.argv:
        return 0
    in_process = "--in-process" in sys.argv
    pair = [refined_mesh(path, folder, CANCEL_PAIR_VERTICES) for path in (source, target)]
    where = "in the window's thread pool" if in_process else "in the child process"
    print(f"cancel latency, {CANCEL_PAIR_VERTICES // 1000}k pair matched {where}, Cancel {CANCEL_INTO_STAGE_S} s "
          f"into each stage ({_machine_load()}):")
    worst = 0.0
    for stage, latency, outcome in measure_cancel(*pair, in_process):
        worst = max(worst, latency if latency == latency else 0.0)
        note = "" if outcome == "cancelled" else f" (the match {outcome} first)"
        print(f"  {stage:<45s} {latency:6.2f} s{note}")
    print(f"worst cancel latency: {worst:.2f} s   target <= {CANCEL_TARGET_S:.0f} s   {_verdict(worst, CANCEL_TARGET_S)}")
    return 0


def measure_responsiveness(source: Path, folder: Path) -> None:
    """Print the start, the 5k open, the pick latency and the first draw of the large meshes."""
    start = measure_start()
    import_seconds, open_seconds, picks, frame_seconds, n_vertices = measure_open_and_pick()
    print(f"app start (import + window + first render): {start:6.2f} s   target <= {START_TARGET_S:.0f} s   "
          f"{_verdict(start, START_TARGET_S)}")
    print(f"matcher import in the background after start (window usable meanwhile): {import_seconds:6.2f} s")
    print(f"open {n_vertices}-vertex mesh -> first render: {open_seconds:6.3f} s   target <= {OPEN_TARGET_S:.0f} s   "
          f"{_verdict(open_seconds, OPEN_TARGET_S)}")
    if not picks:
        print("pick -> highlight: no click hit the mesh")
    else:
        latencies = [latency for latency, _ in picks]
        median, frames = statistics.median(latencies), statistics.median(count for _, count in picks)
        work = median - frames * frame_seconds
        print(f"pick -> highlight (median of {len(latencies)} clicks, both views redrawn): {1000 * median:6.1f} ms "
              f"(max {1000 * max(latencies):.1f} ms)   target <= {1000 * PICK_TARGET_S:.0f} ms   "
              f"{_verdict(median, PICK_TARGET_S)}")
        print(f"  = {frames:.0f} frames x {1000 * frame_seconds:.1f} ms per frame (this machine's OpenGL"
              f"{', software' if _software_gl() else ''}) + {1000 * max(work, 0.0):.1f} ms picking, bookkeeping "
              "and Qt compositing")
    print_first_draws(source, folder)


def print_first_draws(source: Path, folder: Path) -> None:
    for vertices, cold, warm in measure_first_draw([refined_mesh(source, folder, size) for size in _large_sizes()]):
        print(f"open {vertices}-vertex mesh -> first draw: {cold:6.2f} s with an empty disk cache, {warm:6.2f} s "
              "with the mesh cached")


def _software_gl() -> bool:
    """True when VTK renders with Mesa's CPU rasterisers (llvmpipe / softpipe), as under Xvfb."""
    import pyvista as pv

    try:
        report = pv.Report().__repr__().lower()
    except Exception:  # a report is only decoration here
        return False
    return "llvmpipe" in report or "softpipe" in report


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child-start":
        _child_start(float(sys.argv[2]))
    else:
        sys.exit(main())
