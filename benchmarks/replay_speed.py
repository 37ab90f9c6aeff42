"""Replay speed: one machine hour through the naive loop, today's replay and the batch engine.

    .venv/bin/python benchmarks/replay_speed.py [--hours 1] [--runs 3] [--memory-hours 10]

Simulates (once, cached under /work/runs/batch or $CAN_GATEWAY_BENCH_DIR) a
log of `--hours` of machine time, then, runs alternated and each the median
of `--runs`:

- naive: python-can's LogReader, cantools, one ONNX call per sample
  (can_gateway/bench/naive.py);
- today: the replay path as it was before the batch engine (a copy below,
  `todays_replay`: the line reader, the TickDriver, batches of 256 scored in a
  worker thread); the baseline of the >= 3x target;
- batch: `can-gateway replay` as it runs now (the batch engine, the shipped
  windowed model);
- batch + crdnn_stream: the same with the streaming model, when
  models/crdnn_stream.onnx exists (target >= 30x naive);

- the two batch rows again with the per-tick modules compiled by mypyc (setup.py's
  CAN_GATEWAY_NATIVE=1 build; tools/native_build.py makes the copy under build/native
  once, some 2.5 min), each run in a child process that imports the copy
  (`--native off` leaves them out);

then the floors no engine can go below on this log in this run (each part alone:
reading and decoding the log as arrays, the model over every sample, formatting and
writing the decisions), with the ceiling they set on each target and what is left per
sample for everything else (features, guard, supervisor, strategy, encoding);

then checks that the batch and the stream engine write byte-identical
decisions and tx logs for this log, and with `--memory-hours H` replays an
H-hour log (cached too) with the batch engine in a child process and prints
its peak RSS (target <= 1 GB for 10 h).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def todays_replay(log: Path, model: str | None) -> tuple[float, int]:
    """The replay path before the batch engine (kept as the baseline until >= 3x is shown)."""
    from can_gateway.adapters.logfile import read_frames
    from can_gateway.config import Settings
    from can_gateway.core.contracts import Decision
    from can_gateway.gateway.runtime import build_pipeline
    from can_gateway.replay import REPLAY_BATCH, replay_frames

    pipeline = build_pipeline(Settings(), model)
    start = time.perf_counter()
    with open(os.devnull, "w") as sink:
        write = sink.write

        def on_decision(d: Decision) -> None:
            write(d.line())

        stats = replay_frames(
            pipeline, read_frames(log), on_decision=on_decision, batch=REPLAY_BATCH, overlap=True
        )
    return time.perf_counter() - start, stats.decisions


NATIVE_CHILD = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import can_gateway
from can_gateway.bench.replay import replay_once
assert can_gateway.build_kind() == "native", can_gateway.__file__
wall, decisions = replay_once(Path(sys.argv[2]), sys.argv[3] or None, "batch")
print(wall, decisions)
"""


def native_replay(native: Path, log: Path, model: str | None) -> tuple[float, int]:
    """(wall s, decisions) of replay_once in a child that imports the compiled copy."""
    out = subprocess.run(
        [sys.executable, "-c", NATIVE_CHILD, str(native), str(log), model or ""],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    return float(out[-2]), int(out[-1])


def cli_replay(
    checkout: Path, log: Path, model: str | None, out: str = os.devnull
) -> tuple[float, float]:
    """(wall s, CPU s) of `can-gateway replay LOG --out OUT --quiet` run from `checkout`.

    A child process with PYTHONPATH=checkout, so an earlier commit's worktree runs its own
    code on this interpreter and this log; start-up and model load included (the same for
    both checkouts). `--engine batch` is the arrays reader under its old name, which every
    checkout since the batch engine accepts.
    """
    if model and Path(model).exists():
        model = str(Path(model).resolve())  # the child runs in the checkout (below)
    cmd = [sys.executable, "-m", "can_gateway", "replay", str(log.resolve()), "--engine", "batch"]
    cmd += ["--out", out, "--quiet"] + (["--model", model] if model else [])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    # cwd too: `python -m` puts the working directory first on sys.path, before PYTHONPATH
    subprocess.run(cmd, check=True, env=dict(os.environ, PYTHONPATH=str(checkout)), cwd=checkout)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def short_rev(checkout: Path) -> str:
    """The checkout's commit, short; `?` when git cannot say."""
    run = subprocess.run(
        ["git", "-C", str(checkout), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    return run.stdout.strip() or "?"


def compare_checkouts(baseline: Path, log: Path, models: list[str | None], runs: int) -> None:
    """This checkout's replay against `baseline`'s, alternated pair by pair, medians of `runs`."""
    print(
        f"\nthis checkout ({short_rev(ROOT)}) against {baseline} ({short_rev(baseline)}),"
        " `replay` as a child process:"
    )
    for model in models:
        name = Path(model).name if model else "shipped model"
        wall: dict[str, list[float]] = {"this": [], "base": []}
        cpu: dict[str, list[float]] = {"this": [], "base": []}
        for r in range(runs):
            for who, checkout in (("this", ROOT), ("base", baseline)):
                w, c = cli_replay(checkout, log, model)
                wall[who].append(w)
                cpu[who].append(c)
            print(
                f"  run {r + 1} {name}: this {wall['this'][-1]:.2f} s wall {cpu['this'][-1]:.2f} s CPU,"
                f" baseline {wall['base'][-1]:.2f} s wall {cpu['base'][-1]:.2f} s CPU",
                flush=True,
            )
        ratios = [a / b for a, b in zip(cpu["this"], cpu["base"], strict=True)]
        print(
            f"  {name}: median wall {statistics.median(wall['this']):.2f} s vs"
            f" {statistics.median(wall['base']):.2f} s; median CPU {statistics.median(cpu['this']):.2f} s"
            f" vs {statistics.median(cpu['base']):.2f} s; CPU ratio this/baseline, pair by pair:"
            f" median {statistics.median(ratios):.3f} (min {min(ratios):.3f}, max {max(ratios):.3f})"
        )


def native_copy(option: str) -> Path | None:
    """The compiled copy (built if need be), or None with the reason printed."""
    if option == "off":
        return None
    sys.path.insert(0, str(ROOT / "tools"))
    try:
        from native_build import build
    finally:
        sys.path.remove(str(ROOT / "tools"))
    try:
        import mypyc  # noqa: F401
    except ImportError:
        print("native: mypyc (pip install mypy) not there, not measured")
        return None
    try:
        return build(ROOT / "build" / "native" if option == "auto" else Path(option))
    except SystemExit as exc:
        print(f"native: not measured ({exc})")
        return None


def floors(
    log: Path, model: str | None, stream_model: Path | None, samples: int
) -> dict[str, float]:
    """Seconds of each part that every replay of `log` must pay, each timed alone.

    read: the candump reader and the array decoder (replay/candump_arrays.py, replay/array_decode.py);
    windowed / stream: the model over `samples` samples in the engine's batches of
    BATCH_WINDOWS (one window a sample; the stream's state carried), on inputs of the
    right shape (an LSTM's cost does not depend on the values); write: `samples`
    decision lines formatted and written to /dev/null.
    """
    import numpy as np

    from can_gateway.config import Settings
    from can_gateway.replay import pipeline_for
    from can_gateway.replay.array_decode import decode_candidates
    from can_gateway.replay.arrays import BATCH_WINDOWS, message_decoders
    from can_gateway.replay.candump_arrays import read_candump_arrays

    out: dict[str, float] = {}
    pipeline = pipeline_for(Settings(), model, "batch")
    decoders = message_decoders(pipeline)
    sources = frozenset(pipeline.config.bus.source_addresses)
    start = time.perf_counter()
    number = 0
    for arrays in read_candump_arrays(log):
        decode_candidates(arrays, decoders, sources, number)
        number += len(arrays)
    out["read"] = time.perf_counter() - start

    rng = np.random.default_rng(0)
    shape = (BATCH_WINDOWS, pipeline.spec.window, len(pipeline.spec.signals))
    windows = rng.standard_normal(shape).astype(np.float32)
    start = time.perf_counter()
    for a in range(0, samples, BATCH_WINDOWS):
        pipeline.feed.scorer.predict(windows[: min(BATCH_WINDOWS, samples - a)])
    out["windowed"] = time.perf_counter() - start

    if stream_model is not None:
        scorer = pipeline_for(Settings(), str(stream_model), "batch").feed.stream_scorer
        x = rng.standard_normal((BATCH_WINDOWS, windows.shape[2])).astype(np.float32)
        state = None
        start = time.perf_counter()
        for a in range(0, samples, BATCH_WINDOWS):
            _, state = scorer.sequence(x[: min(BATCH_WINDOWS, samples - a)], state)
        out["stream"] = time.perf_counter() - start

    from can_gateway.core.contracts import Decision

    decision = Decision(1765000000.123456, "loading", "loading", 0.98765, True, None, 123.456)
    start = time.perf_counter()
    with open(os.devnull, "w") as sink:
        write = sink.write
        for _ in range(samples):
            write(decision.line())
    out["write"] = time.perf_counter() - start
    return out


def print_floors(
    parts: dict[str, float], naive: float, today: float, samples: int, measured: dict[str, float]
) -> None:
    """The floors, the ceiling each sets on its target, and the per-sample budget left."""
    print("\nfloors (each part alone, this run):")
    for name, label in (
        ("read", "read + decode the log as arrays"),
        ("windowed", "windowed model, every sample"),
        ("stream", "crdnn_stream sequence form, every sample"),
        ("write", "format + write the decision lines"),
    ):
        if name in parts:
            print(
                f"  {label:42} {parts[name]:6.2f} s  {parts[name] / samples * 1e6:5.2f} us/sample"
            )
    fixed = parts["read"] + parts["write"]
    # The windowed model is scored in a second thread while this one works: at best the
    # replay takes as long as the longer of the two.
    windowed_floor = max(parts["windowed"], fixed)
    print(
        f"  windowed: no replay below {windowed_floor:.2f} s, so at most"
        f" {today / windowed_floor:.2f}x today's replay (target 3x needs <= {today / 3:.2f} s)"
    )
    if "stream" in parts:
        floor = fixed + parts["stream"]  # the stream's sequence call is in the replay's thread
        budget = naive / 30 - floor
        print(
            f"  crdnn_stream: no replay below {floor:.2f} s, so at most {naive / floor:.1f}x naive;"
            f" 30x ({naive / 30:.2f} s) leaves {budget / samples * 1e6:.2f} us/sample for the rest,"
        )
        for name, wall in measured.items():
            print(f"    which takes {(wall - floor) / samples * 1e6:.2f} us/sample in {name}")


def cached_log(directory: Path, hours: float, seed: int) -> tuple[Path, float]:
    """A simulated log of `hours` machine hours, written once (path, machine seconds)."""
    from can_gateway.bench.replay import simulated_log

    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"replay_{hours:g}h_seed{seed}.log"
    meta = path.with_suffix(".seconds")
    if not (path.exists() and meta.exists()):
        _, machine_s, _ = simulated_log(path, hours * 3600, seed)
        meta.write_text(f"{machine_s}\n")
    return path, float(meta.read_text())


def peak_rss_mb(log: Path, model: str | None) -> tuple[float, float]:
    """(peak RSS MB, wall s) of `can-gateway replay LOG --out FILE` (batch engine) in a child."""
    out = log.resolve().with_suffix(".decisions.jsonl")
    wall, _ = cli_replay(ROOT, log, model, str(out))
    out.unlink(missing_ok=True)
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, wall


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", help="windowed ONNX model (default: the shipped model)")
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--runs", type=int, default=3, help="0: only the memory run")
    parser.add_argument("--seed", type=int, default=4242)
    parser.add_argument("--memory-hours", type=float, default=0.0, help="0: no memory run")
    parser.add_argument(
        "--dir",
        type=Path,
        default=Path(os.environ.get("CAN_GATEWAY_BENCH_DIR", "/work/runs/batch")),
        help="where the simulated logs are cached",
    )
    parser.add_argument(
        "--native",
        default="auto",
        help="directory of the compiled copy (auto: build/native, built if need be); off: no native rows",
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        help="a checkout of an earlier commit (git worktree add DIR REV): run its `replay`"
        " against this checkout's, alternated, and print the ratio; only that comparison runs",
    )
    args = parser.parse_args()

    from can_gateway.bench.replay import naive_replay_once, replay_once
    from can_gateway.paths import default_model

    if args.runs == 0:
        return memory(args)
    log, machine_s = cached_log(args.dir, args.hours, args.seed)
    stream_model = ROOT / "models" / "crdnn_stream.onnx"
    if args.baseline is not None:
        print(
            f"log: {machine_s / 3600:.2f} h machine time ({log}); load {os.getloadavg()[0]:.1f};"
            f" {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
        )
        models = [args.model] + ([str(stream_model)] if stream_model.exists() else [])
        compare_checkouts(args.baseline.resolve(), log, models, args.runs)
        return 0
    print(f"log: {machine_s / 3600:.2f} h machine time, {log.stat().st_size / 1e6:.1f} MB ({log})")
    print(
        f"model: {Path(args.model) if args.model else default_model().name}; "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )

    runs: list[tuple[str, Callable[[], tuple[float, int]]]] = [
        ("naive loop", lambda: naive_replay_once(log, args.model)),
        ("today's replay (baseline)", lambda: todays_replay(log, args.model)),
        ("batch engine, windowed model", lambda: replay_once(log, args.model, "batch")),
    ]
    if stream_model.exists():
        runs.append(
            ("batch engine, crdnn_stream", lambda: replay_once(log, str(stream_model), "batch"))
        )
    native = native_copy(args.native)
    if native is not None:
        runs.append(("batch, windowed, native", lambda: native_replay(native, log, args.model)))
        if stream_model.exists():
            runs.append(
                (
                    "batch, crdnn_stream, native",
                    lambda: native_replay(native, log, str(stream_model)),
                )
            )
    walls: dict[str, list[float]] = {name: [] for name, _ in runs}
    decisions_of: dict[str, int] = {}
    for r in range(args.runs):  # alternated, so load changes hit every row alike
        for name, fn in runs:
            wall, decisions = fn()
            walls[name].append(wall)
            decisions_of[name] = decisions
            print(f"  run {r + 1}: {name}: {wall:.2f} s", flush=True)
    med = {name: statistics.median(w) for name, w in walls.items()}
    today = med["today's replay (baseline)"]
    print()
    print(f"{'':32} {'median s':>9} {'x real time':>12} {'vs naive':>9} {'vs today':>9}")
    for name, _ in runs:
        print(
            f"{name:32} {med[name]:9.2f} {machine_s / med[name]:12.0f}"
            f" {med['naive loop'] / med[name]:8.2f}x {today / med[name]:8.2f}x"
        )
    batch = med["batch engine, windowed model"]
    print(f"\nbatch vs today's replay: {today / batch:.2f}x (target >= 3x)")
    if stream_model.exists():
        stream = med["batch engine, crdnn_stream"]
        print(f"crdnn_stream batch vs naive: {med['naive loop'] / stream:.2f}x (target >= 30x)")
    else:
        print("crdnn_stream: models/crdnn_stream.onnx not there, not measured")
    if "batch, windowed, native" in med:
        print(
            f"native: windowed {today / med['batch, windowed, native']:.2f}x today's replay"
            f" (target >= 3x)"
            + (
                f", crdnn_stream {med['naive loop'] / med['batch, crdnn_stream, native']:.2f}x"
                " naive (target >= 30x)"
                if "batch, crdnn_stream, native" in med
                else ""
            )
        )

    samples = decisions_of["batch engine, windowed model"]
    parts = floors(log, args.model, stream_model if stream_model.exists() else None, samples)
    print_floors(
        parts,
        med["naive loop"],
        today,
        samples,
        {name: med[name] for name in med if "crdnn_stream" in name},
    )

    same = []
    for engine in ("batch", "stream"):
        out, tx = log.with_suffix(f".{engine}.jsonl"), log.with_suffix(f".{engine}.tx")
        replay_once(log, args.model, engine, out, tx)
        same.append((out.read_bytes(), tx.read_bytes()))
        out.unlink()
        tx.unlink()
    equal = same[0] == same[1]
    print(f"batch == stream (decisions and tx log, byte for byte): {'yes' if equal else 'NO'}")

    if args.memory_hours > 0:
        memory(args)
    return 0 if equal else 1


def memory(args: argparse.Namespace) -> int:
    big, big_s = cached_log(args.dir, args.memory_hours or 10.0, args.seed)
    rss, wall = peak_rss_mb(big, args.model)
    print(
        f"memory: {big_s / 3600:.1f} h log ({big.stat().st_size / 1e6:.0f} MB) replayed by the"
        f" batch engine in {wall:.0f} s, peak RSS {rss:.0f} MB (target <= 1024 MB)"
    )
    return 0 if rss <= 1024 else 1


if __name__ == "__main__":
    raise SystemExit(main())
