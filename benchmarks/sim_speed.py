"""Simulation speed: simulated seconds per wall second (median of 5 runs) and the ratio to real time.

    .venv/bin/python benchmarks/sim_speed.py [--cycles N]

Times `simulate()` alone (the training path) and, separately, the bus-log
encoding that `can-gateway simulate` adds; acceptance is >= 1000x real time
for the simulation.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from can_gateway.sim import simulate, write_bus_log


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=30)
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()

    simulate(2, seed=0)  # warm-up: imports, DBC load
    sim_rates, log_rates = [], []
    simulated_s = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            started = time.perf_counter()
            result = simulate(args.cycles, seed=run)
            wall = time.perf_counter() - started
            simulated_s = result.duration_s
            sim_rates.append(simulated_s / wall)
            started = time.perf_counter()
            write_bus_log(result, Path(tmp) / "bus.log", seed=run)
            log_rates.append(simulated_s / (time.perf_counter() - started))
    sim = statistics.median(sim_rates)
    log = statistics.median(log_rates)
    print(f"cycles per run:          {args.cycles} (~{simulated_s:.0f} simulated s)")
    print(
        f"simulate():              {sim:,.0f} simulated s per wall s (median of {args.runs}), {sim:,.0f}x real time"
    )
    print(f"  min / max of runs:     {min(sim_rates):,.0f} / {max(sim_rates):,.0f}")
    print(f"write_bus_log():         {log:,.0f} simulated s per wall s, {log:,.0f}x real time")
    print(
        f"acceptance (>= 1000x):   {'PASS' if sim >= 1000 else 'FAIL'} ({sim / 1000:.1f}x the requirement)"
    )
    return 0 if sim >= 1000 else 1


if __name__ == "__main__":
    raise SystemExit(main())
