"""Matcher speed and memory: per-stage wall times of ``matcher.match`` and the peak memory of each run.

    .venv/bin/python benchmarks/bench_match.py [--only 5k|50k] [--features descriptors|learned|both] [--threads N]
                                               [--adapt N] [--processes N] [--device auto|cpu|cuda]
    .venv/bin/python benchmarks/bench_match.py --only process|200k|1M --features learned

Cases (each one runs in its own child process, so that its peak resident memory, ``ru_maxrss``, is its own; the
process that computes the target's operators of a large mesh (``matcher.pipeline``) is reported beside it):
  5k   the bundled sample pair resources/samples/creature_a.off (5000 vertices) -> creature_b.off (4800),
       cold (fresh empty cache) then warm (the same cache again, new process: operators and, for learned
       features, the features themselves cached). Targets: cold <= 3 s, warm <= 1 s (learned features: cold <=
       2 s, warm <= 0.5 s). With ``--adapt N`` (learned features only) another warm run adapts the features for
       N steps and the cost per step is printed (its wall time minus the plain warm run's, divided by N).
       Learned features also get warm runs without fusion (``fuse=False``) and without the WKS check
       (``wks_check=False``, so no fusion either), to show what each costs, the fast preset (``fast=True``) cold
       and warm, and warm runs with the feature cache entries removed (operators cached only). The warm default
       and fast runs then repeat the match WARM_REPEATS times in the same process and print the median: what a
       second Match in the running viewer, or the next pair of ``batch``, costs without the first call's costs.
  50k  a procedural creature pair of 50000 -> 48000 vertices (matcher.benchmark.synthetic.make_creature_pair, written to
       .off files first; generating it is not timed), cold. Targets: <= 10 s and <= 2 GB.
  200k, 1M  the sample pair subdivided by midpoints (trimesh) and simplified back (fast-simplification) to 200000 ->
       192000 and 1000000 -> 960000 vertices: the same surfaces with unrelated triangulations, written as binary PLY
       (not timed), cold. Targets: 200k <= 25 s and <= 4 GB, 1M <= 120 s and <= 12 GB.
  process  the whole ``python main.py match SOURCE TARGET -o MAP`` process on the sample pair, from its start (Python
       and library imports included) to its exit: cold (a fresh empty cache) and warm (the same cache again), with
       the import of the library alone beside it. Targets: cold <= 2.8 s, warm <= 2 s, <= 0.5 GB.
Times are those of ``match()`` (file loading included, Python and library imports excluded) except for ``process``.
Every case prints the device that ran (``--device``, default auto: CUDA when torch sees a GPU). Learned features
fall back to WKS descriptors with a warning when the bundled weights are missing; the output says so.
``--threads N`` sets the BLAS / OpenMP / torch thread counts of the children (default: library defaults).
``--processes N`` runs every 5k case in N fresh processes (each cold one with its own fresh cache) and prints the
medians, with each process's wall time: on a noisy machine one fresh process says little.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "resources" / "samples"
GIB = 1024**3
RESULT_PREFIX = "BENCH-RESULT "
TARGETS_S = {("5k", "cold"): 3.0, ("5k", "warm"): 1.0, ("50k", "cold"): 10.0, ("200k", "cold"): 25.0,
             ("1M", "cold"): 120.0, ("process", "cold"): 2.8, ("process", "warm"): 2.0}
LEARNED_TARGETS_S = {("5k", "cold"): 2.0, ("5k", "warm"): 0.5}
MEMORY_TARGET_BYTES = {"50k": 2 * GIB, "200k": 4 * GIB, "1M": 12 * GIB, "process": GIB // 2}
SCALED_PAIRS = {"200k": (200_000, 192_000), "1M": (1_000_000, 960_000)}  # vertices of the scaled sample pairs
STAGES = ("load", "proxy", "operators", "features", "functional maps", "point map", "refinement", "WKS check",
          "second opinion", "carry")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
WARM_REPEATS = 5  # the warm default and --fast cases also repeat the match in their process (the viewer's case)
DEVICE: str | None = None  # --device: the match option of every case (None: the default, auto)


def _child(spec: dict) -> None:
    """Child process: ``match`` on ``spec['source']`` -> ``spec['target']``, 1 + ``spec['repeat']`` times (default 0
    repeats); prints one result line, for the first call, with ``repeat_wall_s``: the repeated calls' wall times."""
    import resource
    import warnings

    sys.path.insert(0, str(ROOT))
    if spec.get("threads"):
        import torch

        torch.set_num_threads(int(spec["threads"]))
    from matcher import match

    def timed_match():
        started = time.perf_counter()
        result = match(spec["source"], spec["target"], features=spec["features"], adapt_steps=spec.get("adapt", 0),
                       **spec.get("options", {}))
        return result, time.perf_counter() - started

    cpu_before = sum(resource.getrusage(who).ru_utime + resource.getrusage(who).ru_stime
                     for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result, wall = timed_match()
        repeat_walls = [timed_match()[1] for _ in range(int(spec.get("repeat", 0)))]
    unit = 1 if sys.platform == "darwin" else 1024  # Linux reports KiB, macOS bytes
    peak_bytes = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * unit
    cpu_s = sum(resource.getrusage(who).ru_utime + resource.getrusage(who).ru_stime
                for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) - cpu_before
    # the largest finished child: the process that computes the target's operators of a large mesh (pipeline)
    worker_peak_bytes = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * unit
    report = {
        "wall_s": wall,
        "cpu_s": cpu_s,
        "repeat_wall_s": repeat_walls,
        "timings": result.timings,
        "feature_source": result.feature_source,
        "warnings": [str(w.message) for w in caught] + [w for w in result.warnings if "learned" in w],
        "peak_bytes": peak_bytes,
        "worker_peak_bytes": worker_peak_bytes,
        "n_vertices": [result.source.n_input_vertices, result.target.n_input_vertices],
        "device": result.options.device,
    }
    print(RESULT_PREFIX + json.dumps(report), flush=True)


def run_case(source: Path, target: Path, features: str, cache_dir: Path, threads: int | None, adapt: int = 0,
             options: dict | None = None, repeat: int = 0) -> dict:
    """Run one match (``adapt`` adaptation steps, other ``match`` keyword ``options``; then ``repeat`` more in the
    same process) in a child process with ``CORRVIEW_CACHE=cache_dir``; its result dict."""
    env = dict(os.environ, CORRVIEW_CACHE=str(cache_dir), PYTHONPATH=str(ROOT))
    if threads:
        env.update({name: str(threads) for name in THREAD_VARIABLES})
    options = {**({"device": DEVICE} if DEVICE else {}), **(options or {})}
    spec = {"source": str(source), "target": str(target), "features": features, "threads": threads, "adapt": adapt,
            "options": options, "repeat": repeat}
    process = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], env=env,
                             capture_output=True, text=True)
    lines = [line for line in process.stdout.splitlines() if line.startswith(RESULT_PREFIX)]
    if process.returncode != 0 or not lines:
        tail = (process.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"benchmark child failed (exit {process.returncode}): {tail}")
    return json.loads(lines[-1][len(RESULT_PREFIX):])


def _verdict(value: float, limit: float | None) -> str:
    if limit is None:
        return ""
    return "ok" if value <= limit else "OVER"


def print_result(size: str, cache_state: str, features: str, runs: list[dict]) -> None:
    """One case's summary from its ``runs`` (one result dict per fresh process): the median wall time and stage times
    over the processes (with every process's wall time when there are several), the repeated matches' median over
    all processes, and the largest peak memory. Verdicts compare medians with the targets."""
    first = runs[0]
    warnings_seen = [message for run in runs for message in run["warnings"]]
    targets = LEARNED_TARGETS_S if features == "learned" and "learned features unavailable" not in " ".join(warnings_seen) else TARGETS_S
    state = cache_state.split(",")[0]
    target_s = targets.get((size, state), TARGETS_S.get((size, state)))
    memory_limit = MEMORY_TARGET_BYTES.get(size)
    used = first["feature_source"]
    label = features if used == features else f"{features} (map kept: {used})"
    print(f"\n[{size} {cache_state}] features: {label}; vertices {first['n_vertices'][0]} -> {first['n_vertices'][1]}; "
          f"device: {first.get('device', '?')}; load average {os.getloadavg()[0]:.2f}")
    for message in dict.fromkeys(warnings_seen):
        print(f"  warning: {message}")
    stage_text = "  ".join(f"{stage} {statistics.median(run['timings'][stage] for run in runs):.2f}"
                           for stage in STAGES if stage in first["timings"])
    print(f"  stages (s{', medians' if len(runs) > 1 else ''}): {stage_text}")
    wall = statistics.median(run["wall_s"] for run in runs)
    target_text = f"   target <= {target_s:g} s  {_verdict(wall, target_s)}" if target_s else ""
    spread = ""
    if len(runs) > 1:
        walls = ", ".join(f"{run_wall:.2f}" for run_wall in sorted(run["wall_s"] for run in runs))
        spread = f" (median of {len(runs)} processes: {walls})"
    cpu = statistics.median(run.get("cpu_s", float("nan")) for run in runs)
    print(f"  match wall time: {wall:.2f} s{spread}{target_text}   (CPU time {cpu:.2f} s, repeats included)")
    repeats = sorted(w for run in runs for w in run.get("repeat_wall_s", []))
    if repeats:
        median = statistics.median(repeats)
        repeat_text = f"   target <= {target_s:g} s  {_verdict(median, target_s)}" if target_s else ""
        print(f"  the same match repeated in the process ({len(repeats)} times in all): median {median:.2f} s "
              f"(min {repeats[0]:.2f}, max {repeats[-1]:.2f}){repeat_text}")
    # at worst both peaks at once: the target is checked against their sum
    peak_bytes = max(run["peak_bytes"] for run in runs)
    worker_bytes = max(run.get("worker_peak_bytes", 0) for run in runs)
    total_bytes = peak_bytes + worker_bytes
    memory_text = f"   target <= {memory_limit / GIB:g} GB  {_verdict(total_bytes, memory_limit)}" if memory_limit else ""
    worker_text = f" + {worker_bytes / GIB:.2f} GiB in its operator worker process" if worker_bytes else ""
    print(f"  peak resident memory (child process): {peak_bytes / GIB:.2f} GiB{worker_text}{memory_text}")


def bench_5k(feature_kinds: list[str], threads: int | None, adapt: int = 0, processes: int = 1) -> None:
    source, target = SAMPLES / "creature_a.off", SAMPLES / "creature_b.off"
    if not (source.is_file() and target.is_file()):
        print(f"5k: sample pair missing ({source}); regenerate it with scripts/make_samples.py")
        return
    for features in feature_kinds:
        # (label, match options, fresh cache first, learned-feature cache entries removed first)
        cases = [("cold", {}, True, False), ("warm", {}, False, False)]
        repeats = {"warm": WARM_REPEATS, "warm, --fast": WARM_REPEATS}
        if features == "learned":
            cases += [("warm, no fusion", {"fuse": False}, False, False),
                      ("warm, no WKS check", {"wks_check": False}, False, False),
                      ("cold, --fast", {"fast": True}, True, False),
                      ("warm, --fast", {"fast": True}, False, False),
                      ("warm operators, features not cached, --fast", {"fast": True}, False, True),
                      ("warm operators, features not cached", {}, False, True)]
        results = {}
        with contextlib.ExitStack() as stack:
            cache_dir = None
            for label, options, fresh, drop_features in cases:
                runs = []
                for _ in range(processes):
                    if fresh:
                        fresh_cache = tempfile.TemporaryDirectory(prefix="corrview-bench-cache-")
                        cache_dir = Path(stack.enter_context(fresh_cache))
                    if drop_features:
                        for entry in cache_dir.glob("v*/features/*.npz"):
                            entry.unlink()
                    runs.append(run_case(source, target, features, cache_dir, threads, options=options,
                                         repeat=repeats.get(label, 0)))
                results[label] = runs
                print_result("5k", label, features, runs)
            if adapt and features == "learned":
                adapted = run_case(source, target, features, cache_dir, threads, adapt=adapt)
                print_result("5k", f"warm, --adapt {adapt}", features, [adapted])
                warm_wall = statistics.median(run["wall_s"] for run in results["warm"])
                per_step = (adapted["wall_s"] - warm_wall) / adapt
                print(f"  adaptation: {per_step:.3f} s per step ({adapt} steps, features stage {adapted['timings']['features']:.2f} s)")


def _write_off(path: Path, vertices, faces) -> None:
    import numpy as np

    with path.open("w") as stream:
        stream.write(f"OFF\n{len(vertices)} {len(faces)} 0\n")
        np.savetxt(stream, vertices, fmt="%.17g")
        np.savetxt(stream, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")


def bench_50k(feature_kinds: list[str], threads: int | None) -> None:
    sys.path.insert(0, str(ROOT))
    from matcher.benchmark.synthetic import make_creature_pair

    with tempfile.TemporaryDirectory(prefix="corrview-bench-50k-") as folder:
        folder = Path(folder)
        started = time.perf_counter()
        pair = make_creature_pair(50000, 48000, seed=0)
        source, target = folder / "creature50k_a.off", folder / "creature50k_b.off"
        _write_off(source, pair.vertices_a, pair.faces_a)
        _write_off(target, pair.vertices_b, pair.faces_b)
        del pair
        print(f"\n(50k pair generated and written in {time.perf_counter() - started:.1f} s, not timed below)")
        for features in feature_kinds:
            with tempfile.TemporaryDirectory(prefix="corrview-bench-cache-", dir=folder) as cache_dir:
                print_result("50k", "cold", features, [run_case(source, target, features, Path(cache_dir), threads)])


def scaled_sample(path: Path, n_vertices: int):
    """(vertices, faces) of the sample mesh at ``path`` subdivided by midpoints until it has more than
    ``n_vertices`` vertices, then simplified back (quadric decimation) to about ``n_vertices``: the same surface with a
    triangulation unrelated to the file's."""
    import fast_simplification
    import numpy as np
    import trimesh

    sys.path.insert(0, str(ROOT))
    from matcher.geometry.mesh import load_mesh

    mesh = load_mesh(path)
    shape = trimesh.Trimesh(mesh.input_vertices, mesh.input_faces, process=False)
    while len(shape.vertices) <= n_vertices:
        shape = shape.subdivide()
    # closed surfaces have about twice as many faces as vertices
    vertices, faces = fast_simplification.simplify(np.asarray(shape.vertices, dtype=np.float32),
                                                   np.asarray(shape.faces, dtype=np.int32),
                                                   target_count=2 * n_vertices - 4)
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def bench_scaled(size: str, feature_kinds: list[str], threads: int | None) -> None:
    """The sample pair scaled to SCALED_PAIRS[size] vertices (binary PLY files, not timed), matched cold."""
    import trimesh

    n_source, n_target = SCALED_PAIRS[size]
    with tempfile.TemporaryDirectory(prefix=f"corrview-bench-{size}-") as folder:
        folder = Path(folder)
        started = time.perf_counter()
        source, target = folder / f"creature{size}_a.ply", folder / f"creature{size}_b.ply"
        for sample, n_vertices, path in ((SAMPLES / "creature_a.off", n_source, source),
                                         (SAMPLES / "creature_b.off", n_target, target)):
            vertices, faces = scaled_sample(sample, n_vertices)
            trimesh.Trimesh(vertices, faces, process=False).export(path, encoding="binary")
            del vertices, faces
        print(f"\n({size} pair made and written in {time.perf_counter() - started:.1f} s, not timed below)")
        for features in feature_kinds:
            with tempfile.TemporaryDirectory(prefix="corrview-bench-cache-", dir=folder) as cache_dir:
                print_result(size, "cold", features, [run_case(source, target, features, Path(cache_dir), threads)])


def _timed_process(command: list[str], env: dict) -> tuple[float, int, float]:
    """(wall seconds from start to exit, peak resident bytes, CPU seconds: user + system) of one process running
    ``command``."""
    started = time.perf_counter()
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - started
    process.returncode = os.waitstatus_to_exitcode(status)
    error = process.stderr.read().decode(errors="replace").strip()
    process.stderr.close()
    if process.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:3])} failed (exit {process.returncode}): "
                           f"{(error.splitlines() or ['(no output)'])[-1]}")
    return wall, usage.ru_maxrss * (1 if sys.platform == "darwin" else 1024), usage.ru_utime + usage.ru_stime


def bench_process(feature_kinds: list[str], threads: int | None, processes: int = 1) -> None:
    """The whole ``main.py match`` process on the sample pair, cold and warm, beside the library's import alone."""
    sys.path.insert(0, str(ROOT))
    from matcher.spectral.nearest import resolve_device

    source, target = SAMPLES / "creature_a.off", SAMPLES / "creature_b.off"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if threads:
        env.update({name: str(threads) for name in THREAD_VARIABLES})
    device = resolve_device(DEVICE or "auto")
    imports = [_timed_process([sys.executable, "-c", "import matcher.pipeline"], env) for _ in range(processes)]
    print(f"\n[process] python -c 'import matcher.pipeline' (torch, scipy and the library): "
          f"{statistics.median(run[0] for run in imports):.2f} s (CPU {statistics.median(run[2] for run in imports):.2f} s), "
          f"{max(run[1] for run in imports) / GIB:.2f} GiB")
    for features in feature_kinds:
        flags = ["--features", features, "--quiet", "--force"] + (["--device", DEVICE] if DEVICE else [])
        results = {"cold": [], "warm": []}
        with tempfile.TemporaryDirectory(prefix="corrview-bench-process-") as folder:
            for run in range(processes):
                cache = Path(folder) / f"cache{run}"
                command = [sys.executable, str(ROOT / "main.py"), "match", str(source), str(target), "-o",
                           str(Path(folder) / "map.txt"), *flags]
                for state in ("cold", "warm"):  # the warm run reuses the cold run's cache
                    results[state].append(_timed_process(command, dict(env, CORRVIEW_CACHE=str(cache))))
        for state, runs in results.items():
            wall = statistics.median(run[0] for run in runs)
            peak = max(run[1] for run in runs)
            cpu = statistics.median(run[2] for run in runs)
            target_s, memory = TARGETS_S[("process", state)], MEMORY_TARGET_BYTES["process"]
            spread = f" (median of {len(runs)}: {', '.join(f'{run[0]:.2f}' for run in sorted(runs))})" if len(runs) > 1 else ""
            print(f"[process {state}] main.py match, features {features}, device {device}: {wall:.2f} s{spread}, "
                  f"CPU {cpu:.2f} s   "
                  f"target <= {target_s:g} s  {_verdict(wall, target_s)}; peak {peak / GIB:.2f} GiB   "
                  f"target <= {memory / GIB:g} GB  {_verdict(peak, memory)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("5k", "50k", "200k", "1M", "process"),
                        help="run one case only (default: 5k and 50k)")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None,
                        help="the match option --device of every case (default: the matcher's default, auto)")
    parser.add_argument("--features", choices=("descriptors", "learned", "both"), default="both")
    parser.add_argument("--threads", type=int, default=None, help="thread count for BLAS / OpenMP / torch in the children")
    parser.add_argument("--adapt", type=int, default=0, metavar="N", help="also time N test-time adaptation steps (learned, 5k)")
    parser.add_argument("--processes", type=int, default=1, metavar="N",
                        help="run each 5k case in N fresh processes and report medians (the first match of a process "
                             "varies a lot on a noisy machine)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(json.loads(args.child))
        return 0
    global DEVICE
    DEVICE = args.device
    feature_kinds = ["descriptors", "learned"] if args.features == "both" else [args.features]
    print(f"bench_match: python {sys.version.split()[0]}, {os.cpu_count()} CPUs, threads: {args.threads or 'default'}, "
          f"device option: {args.device or 'default (auto)'}, load average {os.getloadavg()[0]:.2f}")
    if args.only in (None, "5k"):
        if args.processes < 1:
            parser.error("--processes must be at least 1")
        bench_5k(feature_kinds, args.threads, args.adapt, args.processes)
    if args.only in (None, "50k"):
        bench_50k(feature_kinds, args.threads)
    if args.only in SCALED_PAIRS:
        bench_scaled(args.only, feature_kinds, args.threads)
    if args.only == "process":
        bench_process(feature_kinds, args.threads, args.processes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
