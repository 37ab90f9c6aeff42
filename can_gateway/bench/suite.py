"""The `can-gateway bench` suite: every figure of issue 9, medians of repeated runs.

Each measurement lives in its own module (live.py: latency, CPU, frame rate on
the virtual bus; replay.py: replay speed; benchmarks/startup.py, when the
checkout is there: start-up and memory of the real service process). This
module only decides how long and how often, takes medians and names the keys.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_gateway.bench.live import FULL_BUS_1M_FPS, FULL_BUS_250K_FPS, MACHINE_FPS, run_live

LOADS = (0.0, 0.5, 1.0)  # background traffic, fraction of a full 1 Mbit/s bus


@dataclass(frozen=True)
class Plan:
    repetitions: int = 5
    live_s: float = 6.0
    cpu_s: float = 8.0
    max_fps_s: float = 4.0
    max_fps_ladder: tuple[float, ...] = (7600.0, 15200.0, 30400.0, 60800.0)
    replay_machine_s: float = 3600.0
    naive_replay_machine_s: float = 600.0
    startup_runs: int = 5
    warmup_s: float = 1.0  # window fill and thread start-up, not measured


FULL = Plan()
QUICK = Plan(
    live_s=2.0,
    cpu_s=2.0,
    max_fps_s=2.0,
    max_fps_ladder=(7600.0, 15200.0, 30400.0),
    replay_machine_s=180.0,
    naive_replay_machine_s=90.0,
    warmup_s=0.6,
)
TINY = Plan(  # the tests' plumbing check: every key, no meaningful figure
    repetitions=1,
    live_s=0.3,
    cpu_s=0.3,
    max_fps_s=0.3,
    max_fps_ladder=(2000.0,),
    replay_machine_s=4.0,
    naive_replay_machine_s=4.0,
    startup_runs=0,
    warmup_s=0.3,
)


def _repeat(
    reps: int, label: str, progress: Callable[[str], None], run: Callable[[], float]
) -> tuple[list[float], list[float]]:
    """`reps` runs of `run` (which returns its wall seconds): (walls, CPU seconds)."""
    walls, cpus = [], []
    for rep in range(reps):
        progress(f"{label}, run {rep + 1}/{reps}")
        c0 = time.process_time()
        walls.append(run())
        cpus.append(time.process_time() - c0)
    return walls, cpus


def _median(values: list[float]) -> float:
    finite = [v for v in values if v == v]
    return statistics.median(finite) if finite else float("nan")


def _startup(runs: int, model: str | Path | None) -> tuple[float | None, float | None, str]:
    """benchmarks/startup.py's service_run (a real `can-gateway run` process), when available."""
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "startup.py"
    if runs <= 0:
        return None, None, "skipped"
    if not script.is_file():
        return None, None, f"not measured: {script} is not there (needs the source checkout)"
    import importlib.util

    spec = importlib.util.spec_from_file_location("_cgw_startup_bench", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    first, rss = [], []
    with tempfile.TemporaryDirectory(prefix="cgw-bench-") as tmp:
        for _ in range(runs):
            figures = module.service_run(Path(model) if model else None, Path(tmp))
            first.append(figures["first"])
            rss.append(figures["rss"])
    return _median(first), _median(rss), f"benchmarks/startup.py, median of {runs}"


def run_suite(
    plan: Plan,
    *,
    model: str | Path | None = None,
    progress: Callable[[str], None] = lambda _: None,
) -> dict[str, Any]:
    from can_gateway.bench.replay import naive_replay_once, replay_once, simulated_log

    reps = plan.repetitions
    out: dict[str, Any] = {}
    started = time.monotonic()

    # ---- latency at 0 / 50 / 100 % of a 1 Mbit/s bus; gateway and naive interleaved
    table: dict[str, dict[str, Any]] = {}
    for load in LOADS:
        fps = load * FULL_BUS_1M_FPS
        kinds = ("gateway", "naive", "echo") if load == 1.0 else ("gateway", "naive")
        runs: dict[str, list[Any]] = {k: [] for k in kinds}
        for rep in range(reps):
            for kind in kinds:
                progress(f"latency {kind} at {100 * load:.0f} % load, run {rep + 1}/{reps}")
                runs[kind].append(
                    run_live(kind, fps, plan.live_s, model=model, warmup_s=plan.warmup_s)
                )
        for kind, rs in runs.items():
            table[f"{kind}@{100 * load:.0f}"] = {
                "pipeline": kind,
                "load_percent": 100 * load,
                "background_fps": _median([r.background_fps for r in rs]),
                "p50_us": _median([r.percentile(50) for r in rs]),
                "p99_us": _median([r.percentile(99) for r in rs]),
                "max_us": _median([max(r.latencies_us, default=float("nan")) for r in rs]),
                "commands_per_sample": _median(
                    [r.commands / r.samples if r.samples else float("nan") for r in rs]
                ),
                "machine_frames_lost": sum(r.machine_frames_lost for r in rs),
                "deadline_commands": sum(r.deadline_commands for r in rs),
                "early_tick_fraction": _median([r.early_tick_fraction for r in rs]),
                "cpu_percent": _median([r.cpu_percent for r in rs]),
                "runs": len(rs),
            }
    full = table["gateway@100"]
    out["e2e_latency_p50_us"] = full["p50_us"]
    out["e2e_latency_p99_us"] = full["p99_us"]
    out["e2e_latency_max_us"] = full["max_us"]
    out["naive_e2e_latency_p99_us"] = table["naive@100"]["p99_us"]
    out["echo_e2e_latency_p99_us"] = table["echo@100"]["p99_us"]

    # ---- CPU at the nominal load: machine + a full 250 kbit/s J1939 bus
    cpu = []
    for rep in range(reps):
        progress(f"CPU at nominal load, run {rep + 1}/{reps}")
        cpu.append(
            run_live(
                "gateway", FULL_BUS_250K_FPS, plan.cpu_s, model=model, warmup_s=plan.warmup_s
            ).cpu_percent
        )
    out["cpu_percent_nominal"] = _median(cpu)

    # ---- highest total frame rate kept up with (no machine frame lost, a command per sample)
    sustained = MACHINE_FPS
    ladder = []
    for fps in plan.max_fps_ladder:
        progress(f"sustained rate: {fps:.0f} background frames/s")
        r = run_live("gateway", fps, plan.max_fps_s, model=model, warmup_s=plan.warmup_s)
        ladder.append(
            {
                "requested_fps": fps,
                "achieved_fps": r.background_fps,
                "kept_up": r.kept_up,
                "machine_frames_lost": r.machine_frames_lost,
                "p99_us": r.percentile(99),
            }
        )
        if not r.kept_up:
            break
        sustained = r.total_fps
    out["max_sustained_fps"] = sustained
    out["max_sustained_fps_limited_by"] = (
        "the gateway"
        if ladder
        and not ladder[-1]["kept_up"]
        and ladder[-1]["achieved_fps"] >= 0.97 * ladder[-1]["requested_fps"]
        else "the in-process traffic generator or the ladder's top"
    )

    # ---- replay speed: real replay over `replay_machine_s`, naive loop over a shorter log
    with tempfile.TemporaryDirectory(prefix="cgw-bench-") as tmp:
        progress(f"simulating {plan.replay_machine_s / 3600:.2f} h of machine time")
        log, machine_s, _ = simulated_log(Path(tmp) / "bus.log", plan.replay_machine_s)
        naive_log, naive_machine_s, _ = simulated_log(
            Path(tmp) / "naive.log", plan.naive_replay_machine_s
        )
        walls, cpus = _repeat(reps, "replay", progress, lambda: replay_once(log, model)[0])
        naive_walls, naive_cpus = _repeat(
            reps, "naive replay", progress, lambda: naive_replay_once(naive_log, model)[0]
        )
    out["replay_speedup_vs_realtime"] = machine_s / _median(walls)
    out["naive_replay_speedup_vs_realtime"] = naive_machine_s / _median(naive_walls)
    out["replay_cpu_speedup_vs_realtime"] = machine_s / _median(cpus)
    out["naive_replay_cpu_speedup_vs_realtime"] = naive_machine_s / _median(naive_cpus)
    out["replay_machine_s"] = machine_s
    out["naive_replay_machine_s"] = naive_machine_s

    # ---- start-up and memory of the real service process
    progress("start-up and memory")
    first, rss, how = _startup(plan.startup_runs, model)
    out["startup_to_first_decision_s"] = first
    out["rss_mb"] = rss
    out["startup_method"] = how

    out["table"] = list(table.values())
    out["max_fps_ladder"] = ladder
    out["machine"] = {
        "cpus": os.cpu_count(),
        "load_average_1min_at_end": round(os.getloadavg()[0], 2),
        "python": sys.version.split()[0],
        "platform": sys.platform,
    }
    out["plan"] = {k: v for k, v in vars(plan).items()}
    out["bench_wall_s"] = round(time.monotonic() - started, 1)
    return out


TARGETS = {
    "e2e_latency_p99_us": ("<=", 1000.0),
    "replay_speedup_vs_realtime": (">=", 1000.0),
    "cpu_percent_nominal": ("<=", 5.0),
}


def verdicts(results: dict[str, Any]) -> dict[str, bool]:
    out = {}
    for key, (op, limit) in TARGETS.items():
        value = results.get(key)
        ok = value is not None and (value <= limit if op == "<=" else value >= limit)
        out[key] = bool(ok)
    naive = results.get("naive_e2e_latency_p99_us")
    out["e2e_latency_p99_no_worse_than_naive"] = bool(
        naive is not None and results["e2e_latency_p99_us"] <= naive
    )
    return out


def format_report(results: dict[str, Any]) -> str:
    lines = [
        "end-to-end latency, completing machine frame -> command frame (virtual bus), medians:",
        f"{'pipeline':10} {'load':>6} {'bg frames/s':>12} {'p50 us':>9} {'p99 us':>9} {'max us':>9}"
        f" {'cmd/sample':>10} {'lost':>5} {'no-frame':>8} {'CPU %':>6}",
    ]
    for row in results["table"]:
        lines.append(
            f"{row['pipeline']:10} {row['load_percent']:5.0f}% {row['background_fps']:12.0f}"
            f" {row['p50_us']:9.0f} {row['p99_us']:9.0f} {row['max_us']:9.0f}"
            f" {row['commands_per_sample']:10.2f} {row['machine_frames_lost']:5d}"
            f" {row['deadline_commands']:8d} {row['cpu_percent']:6.1f}"
        )
    ok = verdicts(results)

    def mark(key: str) -> str:
        return "met" if ok.get(key) else "MISSED"

    def num(key: str, fmt: str) -> str:
        value = results.get(key)
        return "n/a" if value is None else format(value, fmt)

    lines += [
        "",
        f"e2e p99 at 100 % load      {num('e2e_latency_p99_us', '.0f'):>10} us  (target <= 1000: {mark('e2e_latency_p99_us')};"
        f" naive {num('naive_e2e_latency_p99_us', '.0f')} us: {'no worse' if ok['e2e_latency_p99_no_worse_than_naive'] else 'WORSE'};"
        f" bare echo loop {num('echo_e2e_latency_p99_us', '.0f')} us)",
        f"max sustained total rate   {num('max_sustained_fps', '.0f'):>10} frames/s  (limited by {results['max_sustained_fps_limited_by']})",
        f"CPU at nominal load        {num('cpu_percent_nominal', '.1f'):>10} % of a core  (target <= 5: {mark('cpu_percent_nominal')})",
        f"replay                     {num('replay_speedup_vs_realtime', '.0f'):>10} x real time wall, {num('replay_cpu_speedup_vs_realtime', '.0f')} x per CPU second"
        f"  (target >= 1000: {mark('replay_speedup_vs_realtime')})",
        f"naive replay               {num('naive_replay_speedup_vs_realtime', '.0f'):>10} x real time wall, {num('naive_replay_cpu_speedup_vs_realtime', '.0f')} x per CPU second",
        f"start-up to first decision {num('startup_to_first_decision_s', '.2f'):>10} s   resident memory {num('rss_mb', '.1f')} MB  ({results['startup_method']})",
        f"machine: {results['machine']['cpus']} CPUs, load average {results['machine']['load_average_1min_at_end']} at the end;"
        f" bench took {results['bench_wall_s']:.0f} s",
    ]
    return "\n".join(lines)
