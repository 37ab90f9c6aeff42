"""Replay speed: one hour of simulated machine time through the full pipeline.

    .venv/bin/python benchmarks/replay_speed.py [--model M] [--hours 1] [--runs 5]

Simulates enough Y cycles for `--hours` of machine time, writes the candump
log, then replays it `--runs` times exactly as `can-gateway replay` does
(read, decode, validate, features, model, supervisor, strategy, encode,
decisions JSONL to /dev/null). Prints the median wall and CPU seconds, the
speed-up over real time and per-sample costs; as baselines measured in the
same run: reading the log alone, and the same replay with one model call per
tick (as live runs it) instead of batches.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def timed(fn):  # type: ignore[no-untyped-def]
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", help="ONNX model (default: the shipped model)")
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--baseline-runs", type=int, default=3)
    parser.add_argument("--seed", type=int, default=4242)
    args = parser.parse_args()

    from can_gateway.adapters.logfile import read_frames
    from can_gateway.bench.replay import simulated_log
    from can_gateway.cli.replay import REPLAY_BATCH, decision_line, replay_frames
    from can_gateway.config import Settings
    from can_gateway.runtime import build_pipeline

    settings = Settings()
    probe = build_pipeline(settings, args.model)  # fails early, with one line, without a model
    with tempfile.TemporaryDirectory() as tmp:
        log, machine_s, n_frames = simulated_log(
            Path(tmp) / "bus.log", args.hours * 3600, args.seed
        )
        samples = n_frames // 2  # two machine messages per 20 ms sample
        print(
            f"log: {machine_s / 3600:.2f} h machine time, {n_frames} frames, {log.stat().st_size / 1e6:.1f} MB"
        )
        print(
            f"model: {probe.scorer.__class__.__name__} window {probe.spec.window}; {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}"
        )

        def replay(batch: int) -> int:
            pipeline = build_pipeline(settings, args.model)
            with open(os.devnull, "w") as sink:
                write = sink.write

                def on_decision(d: dict) -> None:
                    write(decision_line(d))

                # As the CLI replays: batches scored in a worker thread while the next is prepared.
                stats = replay_frames(
                    pipeline,
                    read_frames(log),
                    on_decision=on_decision,
                    batch=batch,
                    overlap=batch > 1,
                )
            return stats.decisions

        def read_only() -> int:
            return sum(1 for _ in read_frames(log))

        rows = []
        for name, fn, runs in (
            ("read log only", read_only, args.baseline_runs),
            (f"replay, batches of {REPLAY_BATCH}", lambda: replay(REPLAY_BATCH), args.runs),
            ("replay, one model call per tick", lambda: replay(1), args.baseline_runs),
        ):
            walls, cpus = [], []
            count = 0
            for _ in range(runs):
                wall, cpu, count = timed(fn)
                walls.append(wall)
                cpus.append(cpu)
            rows.append((name, statistics.median(walls), statistics.median(cpus), count, runs))

        print()
        print(
            f"{'':34} {'wall s':>8} {'cpu s':>8} {'x real time':>12} {'us/sample':>10}  (median of)"
        )
        for name, wall, cpu, _count, runs in rows:
            print(
                f"{name:34} {wall:8.2f} {cpu:8.2f} {machine_s / wall:12.0f} {1e6 * wall / samples:10.1f}  ({runs})"
            )
        main_wall = rows[1][1]
        print()
        print(
            f"one hour of machine time replays in {main_wall * 3600 / machine_s:.2f} s wall ({rows[1][2] * 3600 / machine_s:.2f} s CPU); target < 10 s"
        )
        print(f"batching speed-up over one model call per tick: {rows[2][1] / main_wall:.2f}x")
        print(f"decisions per run: {rows[1][3]} for {samples} samples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
