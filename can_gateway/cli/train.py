"""`can-gateway train`: one model, or the paper's whole matrix (`--matrix`)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from can_gateway.train.dataset import DataConfig

HELP = "train a CRDNN / DNN phase model on simulated Y cycles (needs the train extra)"
ARCHS = ("crdnn_2lstm", "crdnn_1lstm", "crdnn_2bilstm", "dnn")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arch", choices=ARCHS, default="crdnn_2lstm")
    parser.add_argument("--window", type=int, choices=(9, 15, 25), default=25)
    parser.add_argument(
        "--cycles",
        type=int,
        default=120,
        help="cycles in the training pool (80/20 train/validation)",
    )
    parser.add_argument(
        "--test-cycles", type=int, default=None, help="held-out-seed test cycles (default cycles/4)"
    )
    parser.add_argument(
        "--heldout-cycles", type=int, default=None, help="held-out-driver cycles (default cycles/6)"
    )
    parser.add_argument(
        "--heldout-driver", default="novice", help="driver profile kept out of training"
    )
    parser.add_argument(
        "--seed", type=int, default=1, help="data seed (test seeds are derived from it)"
    )
    parser.add_argument("--train-seed", type=int, default=0, help="seed of weights and batch order")
    parser.add_argument(
        "--label-noise", type=float, default=0.0, help="share of mislabelled pool samples"
    )
    parser.add_argument(
        "--lookahead",
        type=int,
        default=0,
        help="label the sample this many before the window's end",
    )
    parser.add_argument("--epochs", type=int, default=40, help="maximum epochs")
    parser.add_argument(
        "--lr", type=float, default=1e-3, help="initial learning rate (x0.9 per epoch)"
    )
    parser.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="stop a run after about this many CPU seconds",
    )
    parser.add_argument(
        "--patience",
        type=int,
        default=5,
        help="epochs without a better validation cost before stopping",
    )
    parser.add_argument(
        "--threads", type=int, default=2, help="torch threads for a single run (at most 2)"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("models"), help="directory for the checkpoint and export"
    )
    parser.add_argument("--name", default=None, help="model name (default ARCH_wWINDOW)")
    parser.add_argument(
        "--init-from", type=Path, default=None, help="continue training from this checkpoint"
    )
    parser.add_argument("--no-export", action="store_true", help="write the checkpoint only")
    parser.add_argument("--cache-dir", type=Path, default=None, help="simulated data cache")
    parser.add_argument(
        "--matrix",
        action="store_true",
        help="3 architectures x 3 windows + DNN, report in --reports",
    )
    parser.add_argument(
        "--reports", type=Path, default=Path("reports"), help="where --matrix writes"
    )
    parser.add_argument(
        "--runs-dir", type=Path, default=None, help="where --matrix keeps checkpoints"
    )
    parser.add_argument("--workers", type=int, default=2, help="parallel runs for --matrix")
    parser.add_argument(
        "--budget-scale", type=float, default=1.0, help="scale the matrix's per-run CPU budgets"
    )
    parser.add_argument(
        "--deadline-min",
        type=float,
        default=None,
        help="end the whole matrix within this many minutes",
    )
    parser.add_argument(
        "--skip",
        default="",
        help="matrix runs not to train, comma-separated (e.g. crdnn_2lstm_w25)",
    )
    parser.add_argument(
        "--add-checkpoint",
        type=Path,
        action="append",
        default=[],
        help="a checkpoint trained apart on the same data to add to the matrix report (repeatable)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="keep the rows of the existing REPORTS/matrix.json, train only the rest",
    )
    parser.add_argument("--smoke", action="store_true", help="tiny data and 2 epochs (CI)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from can_gateway.cli import CliError
    from can_gateway.train.dataset import DataConfig, default_cache_dir

    if args.cycles < 2:
        raise CliError("--cycles must be at least 2 (one for training, one for validation)")
    if not 0 <= args.lookahead < args.window:
        raise CliError(f"--lookahead must be in 0..{args.window - 1}")
    if not 0.0 <= args.label_noise < 0.5:
        raise CliError("--label-noise must be in [0, 0.5)")
    data = DataConfig(
        pool_cycles=args.cycles,
        test_cycles=args.test_cycles or max(2, args.cycles // 4),
        heldout_cycles=args.heldout_cycles or max(2, args.cycles // 6),
        seed=args.seed,
        heldout_driver=args.heldout_driver,
        label_noise=args.label_noise,
    )
    epochs = args.epochs
    if args.smoke:
        from can_gateway.train.matrix import smoke_data

        data, epochs = smoke_data(args.seed), 2
    _check_driver(data.heldout_driver)
    cache_dir = args.cache_dir or default_cache_dir()
    if args.matrix:
        return _run_matrix(args, data, cache_dir, epochs)
    return _run_single(args, data, cache_dir, epochs)


def _check_driver(name: str) -> None:
    from can_gateway.cli import CliError

    try:
        from can_gateway.sim import DRIVER_PROFILES
    except ImportError:
        return
    if name not in DRIVER_PROFILES:
        raise CliError(f"unknown driver profile {name!r}; choose from {', '.join(DRIVER_PROFILES)}")


def _run_matrix(args: argparse.Namespace, data: DataConfig, cache_dir: Path, epochs: int) -> int:
    from can_gateway.cli import CliError
    from can_gateway.train.matrix import matrix_jobs, run_matrix

    runs_dir = args.runs_dir or (
        cache_dir.parent / "matrix-runs" / ("smoke" if args.smoke else data.key())
    )
    jobs = matrix_jobs(
        data,
        cache_dir,
        runs_dir,
        max_epochs=epochs,
        budget_scale=0.05 if args.smoke else args.budget_scale,
        lr=args.lr,
        lookahead=args.lookahead,
        seed=args.train_seed,
        deadline_unix=None if args.deadline_min is None else time.time() + 60 * args.deadline_min,
    )
    from can_gateway.train.matrix import result_from_checkpoint

    previous: list[dict[str, Any]] = []
    wall_before = 0.0
    matrix_json = args.reports / "matrix.json"
    if args.resume and matrix_json.is_file():
        old = json.loads(matrix_json.read_text())
        previous = [r for r in old.get("runs", []) if "skipped" not in r]
        wall_before = float(old.get("wall_seconds", 0.0))
    for ckpt in args.add_checkpoint:
        if not ckpt.is_file():
            raise CliError(f"checkpoint {ckpt} does not exist")
        row = result_from_checkpoint(ckpt, data, cache_dir, runs_dir)
        previous = [r for r in previous if r["name"] != row["name"]] + [row]
    have = {r["name"] for r in previous}
    skip = {s.strip() for s in args.skip.split(",") if s.strip()} | have
    results = run_matrix(
        [j for j in jobs if j.name not in skip],
        args.reports,
        workers=max(1, min(args.workers, 2)),
        progress=not args.quiet,
        previous=previous,
        wall_before_s=wall_before,
        template=jobs[0],
    )
    for r in results:
        if "skipped" in r:
            print(f"{r['name']:<20} not run: {r['skipped']}")
            continue
        c = r["metrics"]["combined"]
        print(
            f"{r['name']:<20} params {r['parameters']:>6}  acc {100 * c['accuracy']:6.2f} %  "
            f"F1 macro {c['f1_macro']:.4f}  L<->U {c['loading_unloading_confusions']}  {r['seconds']:.0f} s"
        )
    print(f"report: {args.reports / 'matrix.md'}; checkpoints: {runs_dir}")
    return 0


def _run_single(args: argparse.Namespace, data: DataConfig, cache_dir: Path, epochs: int) -> int:
    from can_gateway.cli import CliError
    from can_gateway.train.dataset import build_split, load_recordings
    from can_gateway.train.export import export_bundle, save_checkpoint
    from can_gateway.train.fit import TrainConfig, train_model
    from can_gateway.train.matrix import evaluate_tests
    from can_gateway.train.models import ModelConfig

    recs = load_recordings(data, cache_dir)
    split = build_split(recs, data, args.window, args.lookahead)
    mcfg = ModelConfig(arch=args.arch, window=args.window)
    tcfg = TrainConfig(
        lr=args.lr,
        max_epochs=epochs,
        patience=args.patience,
        time_budget_s=args.time_budget,
        seed=args.train_seed,
        threads=args.threads,
    )
    init_state, previous = None, None
    if args.init_from is not None:
        from can_gateway.train.export import load_checkpoint

        if not args.init_from.is_file():
            raise CliError(f"checkpoint {args.init_from} does not exist")
        model, prev_cfg, _, ckpt = load_checkpoint(args.init_from)
        if prev_cfg != mcfg:
            raise CliError(f"{args.init_from} has another architecture or window than this run")
        # Only the weights are reused as a starting point: features and statistics are this run's.
        init_state, previous = model.state_dict(), ckpt.get("training")
    res = train_model(
        mcfg, split.train, split.val, tcfg, progress=not args.quiet, init_state=init_state
    )
    metrics, _ = evaluate_tests(res.model, split)
    training = res.record(split.description)
    if previous is not None:
        training["continued_from"] = {
            "checkpoint": args.init_from.name,
            "epochs_run": previous.get("epochs_run"),
            "best_epoch": previous.get("best_epoch"),
            "train_config": previous.get("train_config"),
            "seconds": previous.get("seconds"),
            "cpu_seconds": previous.get("cpu_seconds"),
            "history": previous.get("history"),
            "continued_from": previous.get("continued_from"),
        }
    name = args.name or f"{args.arch}_w{args.window}"
    ckpt_path = save_checkpoint(
        args.out / f"{name}.ckpt",
        res.model,
        mcfg,
        split.spec,
        training,
        metrics,
        input_envelope=split.input_envelope,
    )
    out = {
        "checkpoint": str(ckpt_path),
        "parameters": res.parameters,
        "seconds": round(res.seconds, 1),
    }
    if not args.no_export:
        out.update({k: str(v) for k, v in export_bundle(ckpt_path, args.out / name).items()})
    out["metrics"] = {
        k: {m: v[m] for m in ("accuracy", "f1_macro", "loading_unloading_confusions")}
        for k, v in metrics.items()
    }
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0
