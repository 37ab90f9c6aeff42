"""Fleet throughput: logs per hour on a LocalCluster of 1 worker and of N workers.

    .venv/bin/python benchmarks/fleet_scaling.py [--logs 8] [--minutes 60] [--workers 1,2]
        [--engines batch[,stream]] [--runs 1]

Simulates `--logs` candump logs of `--minutes` machine time each (different
seeds), then runs `can-gateway fleet`'s library (run_fleet + the report page)
over them on a fresh LocalCluster per run, for each replay engine and worker
count, runs interleaved. Prints per engine and worker count the median wall
seconds (cluster start to report written), logs per hour and machine-hours per
hour, and the throughput of each as a ratio to the first (the first engine on
the first worker count: the baseline, same run). With two engines it also
checks that their decisions are the same.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--logs", type=int, default=8)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--model", help="ONNX model (default: the shipped model)")
    parser.add_argument(
        "--engines",
        default="batch",
        help="replay engines, comma-separated (batch,stream: both, interleaved, vs the first)",
    )
    args = parser.parse_args()
    counts = [int(n) for n in args.workers.split(",")]
    engines = args.engines.split(",")

    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]
    )  # the workers import this checkout, like this process

    from can_gateway.bench.replay import simulated_log
    from can_gateway.config import Settings
    from can_gateway.fleet.inputs import log_inputs
    from can_gateway.fleet.report import write_report
    from can_gateway.fleet.run import run_fleet
    from can_gateway.fleet.task import make_job

    settings = Settings()
    jobs = {engine: make_job(settings, args.model, engine) for engine in engines}
    configs = [(engine, n) for engine in engines for n in counts]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "logs").mkdir()
        machine_s = 0.0
        for i in range(args.logs):
            _, seconds, _ = simulated_log(root / "logs" / f"log{i}.log", args.minutes * 60, 500 + i)
            machine_s += seconds
        logs = log_inputs([str(root / "logs")])
        print(
            f"{dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC; {os.cpu_count()} CPUs, "
            f"load {os.getloadavg()[0]:.1f}; {len(logs)} logs, {machine_s / 3600:.2f} h machine time"
        )
        walls: dict[tuple[str, int], list[float]] = {c: [] for c in configs}
        cpus: dict[tuple[str, int], list[float]] = {c: [] for c in configs}  # task CPU s / wall s
        decisions: dict[str, bytes] = {}
        for run in range(args.runs):
            for engine, n in configs:
                out = root / f"out-{engine}-{n}-{run}"
                start = time.perf_counter()
                result = run_fleet(logs, jobs[engine], out, workers=n)
                write_report(
                    out / "report.html",
                    result.summary,
                    result.cycles,
                    result.fault_bins,
                    period_s=settings.gateway.tick_period_s,
                )
                walls[engine, n].append(time.perf_counter() - start)
                assert result.failed == 0, result.summary
                cpus[engine, n].append(
                    sum(r["cpu_s"] for r in result.summary) / walls[engine, n][-1]
                )
                decisions.setdefault(engine, _decisions(out))
                print(
                    f"run {run + 1}, {engine} engine, {n} workers: {walls[engine, n][-1]:.1f} s, "
                    f"{cpus[engine, n][-1]:.2f} cores busy with tasks, load {os.getloadavg()[0]:.1f}",
                    flush=True,
                )
    base = statistics.median(walls[configs[0]])
    print()
    print(
        f"{'engine':>7} {'workers':>8} {'wall s':>8} {'logs/h':>8} {'machine-h/h':>12} "
        f"{'vs first':>9} {'cores busy':>11}"
    )
    for engine, n in configs:
        wall = statistics.median(walls[engine, n])
        print(
            f"{engine:>7} {n:8d} {wall:8.1f} {len(logs) * 3600 / wall:8.1f} {machine_s / wall:12.1f} "
            f"{base / wall:8.2f}x {statistics.median(cpus[engine, n]):11.2f}"
        )
    if len(decisions) > 1:
        same = len(set(decisions.values())) == 1
        print(f"decisions the same with every engine: {'yes' if same else 'NO'}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    return 0


def _decisions(out: Path) -> bytes:
    """A digest of a fleet run's decision files (path and every column), in path order."""
    import hashlib

    import pyarrow.parquet as pq

    digest = hashlib.sha256()
    for f in sorted((out / "decisions").rglob("*.parquet")):
        digest.update(f.relative_to(out).as_posix().encode())
        digest.update(repr(pq.read_table(f).to_pydict()).encode())
    return digest.digest()


if __name__ == "__main__":
    raise SystemExit(main())
