"""Check that a refactoring changed no output map: SHA-256 digests of the maps of a fixed set of pairs.

    .venv/bin/python benchmarks/check_maps_unchanged.py --record benchmarks/reference_maps.json
    .venv/bin/python benchmarks/check_maps_unchanged.py --check benchmarks/reference_maps.json

Pairs: the bundled sample pair, and (when ``--data`` holds the benchmark meshes, default ``../shared/data``) one
SMAL_r, one FAUST_a and one TOSCA_r test pair. Presets: the default, ``fast=True`` and
``features='descriptors'``. Each run uses a fresh empty cache, so that no cached operator or feature hides a
change. Only digests are stored (no mesh and no map of the benchmark data enters the repository). ``--check``
prints one line per (pair, preset) and exits 1 when any digest differs or is missing.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "resources" / "samples"
PRESETS = {"default": {}, "fast": {"fast": True}, "descriptors": {"features": "descriptors"}}
DATA_PAIRS = {
    "SMAL_r": ("SMAL_r/shapes_test/cow2.off", "SMAL_r/shapes_test/hippos.off"),
    "FAUST_a": ("FAUST_a/shapes_test/tr_reg_080.off", "FAUST_a/shapes_test/tr_reg_091.off"),
    "TOSCA_r": ("TOSCA_r/cat0.off", "TOSCA_r/cat10.off"),
}


def _pairs(data: Path) -> dict[str, tuple[Path, Path]]:
    pairs = {"sample": (SAMPLES / "creature_a.off", SAMPLES / "creature_b.off")}
    for name, (source, target) in DATA_PAIRS.items():
        if (data / source).exists() and (data / target).exists():
            pairs[name] = (data / source, data / target)
    return pairs


def _digest(array) -> str:
    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(array, dtype=np.int64).tobytes()).hexdigest()


def digests(data: Path) -> dict[str, str]:
    """{'<pair>/<preset>': digest of source_to_target and target_to_source}."""
    from matcher import match

    result = {}
    for pair, (source, target) in _pairs(data).items():
        for preset, options in PRESETS.items():
            with tempfile.TemporaryDirectory() as cache:
                os.environ["CORRVIEW_CACHE"] = cache
                corr = match(str(source), str(target), **options)
            result[f"{pair}/{preset}"] = _digest(corr.source_to_target) + ":" + _digest(corr.target_to_source)
            print(f"{pair}/{preset}: done", flush=True)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", type=Path, help="write the digests to this JSON file")
    mode.add_argument("--check", type=Path, help="compare the digests with this JSON file")
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    now = digests(args.data)
    if args.record:
        args.record.write_text(json.dumps(now, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(now)} digests in {args.record}")
        return 0
    reference = json.loads(args.check.read_text())
    failed = 0
    for key in sorted(set(reference) | set(now)):
        if key not in now:
            print(f"{key}: not run (data missing?)")
            failed += 1
        elif key not in reference:
            print(f"{key}: no reference digest")
        elif now[key] == reference[key]:
            print(f"{key}: identical")
        else:
            print(f"{key}: CHANGED")
            failed += 1
    print("all maps bit-identical" if not failed else f"{failed} map(s) changed or missing")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
