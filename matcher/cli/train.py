"""The ``train`` sub-command: unsupervised training of the DiffusionNet features (:mod:`matcher.learning.training`).

Declaring it imports nothing heavy; torch and the training code are imported when the command runs.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from matcher.cli.common import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_OK, describe, error

__all__ = ["register", "run_train"]

SUMMARY = "unsupervised training of the DiffusionNet feature extractor"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``train`` to ``subparsers``."""
    parser = subparsers.add_parser(
        "train",
        help=SUMMARY,
        description="Train DiffusionNet features without ground truth (DUO-FMNet-style losses) on the training "
                    "splits of SMAL_r and FAUST_r.")
    parser.add_argument("--data", type=Path, default=Path("../shared/data"), help="benchmark data folder")
    parser.add_argument("--out", type=Path, required=True, help="run folder (config, checkpoint, losses.jsonl)")
    parser.add_argument("--config", type=Path, default=None, help="JSON config (default configs/default.json)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config entry, e.g. --set lr=5e-4 --set loss_weights.coupling=0")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    parser.add_argument("--steps", type=int, default=None, help="total number of steps (overrides the config)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes that compute the training meshes' operators before the first step "
                             "(into the disk cache; default: the number of cores)")
    parser.add_argument("--export", action="store_true",
                        help="after training, write the model as bundled weights (see --export-path)")
    parser.add_argument("--export-path", type=Path, default=None,
                        help="where --export writes (default: the bundled weights, "
                             "resources/weights/diffusionnet_default.pt)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    """Handler of ``train``; returns the exit code (2, with one stderr line, for bad input or a failed run)."""
    import torch

    from matcher.geometry.remesh import RemeshUnavailable
    from matcher.learning.learned import DEFAULT_WEIGHTS, WeightsUnavailable
    from matcher.learning.training import export_weights, load_config, run_training

    try:
        if args.threads is not None:
            if args.threads < 1:
                raise ValueError("--threads must be >= 1")
            torch.set_num_threads(args.threads)
        workers = (os.cpu_count() or 1) if args.workers is None else args.workers
        if workers < 1:
            raise ValueError("--workers must be >= 1")
        if args.device == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device available")
        if args.resume and (args.config is not None or args.overrides):
            raise ValueError("--resume continues with the run's stored config; drop --config/--set "
                             "(only --steps may change)")
        config = None if args.resume else load_config(args.config, args.overrides)
        reached = run_training(config, args.out, args.data, resume=args.resume, steps=args.steps,
                               device=args.device, show_progress=not args.no_progress, workers=workers)
        print(f"run {args.out}: {reached} steps trained")
        if args.export:
            path = export_weights(args.out, args.export_path if args.export_path is not None else DEFAULT_WEIGHTS)
            print(f"exported weights to {path}")
    except (ValueError, OSError, FloatingPointError, WeightsUnavailable, RemeshUnavailable) as exception:
        error(describe(exception))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        error("interrupted")
        return EXIT_INTERRUPTED
    return EXIT_OK
