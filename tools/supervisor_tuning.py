"""The supervisor's tuning on the leave-domains-out study's TRAINING runs only.

Re-creates the study's split (can_gateway/train/leave_out.py `Plan`), writes each
training-domain run as a candump log, replays it through the real pipeline
(`evaluate`'s `replay_decisions`) once, recording what the supervisor is given per
sample (time, model output, validity, fault), and then decides those inputs again
under each configuration to compare (the supervisor kernel, compiled when numba is
there: the same decisions as the pipeline's), scored against the run's truth:
per-sample accuracy, spurious work segments per machine hour, segmental F1@50
(median over runs), Y cycles within 2 % (analysis/segments.py). The test runs
(in domain and out of domain) are never touched: tools/domain_eval.py is for those.

    python tools/supervisor_tuning.py --out reports/supervisor_tuning.md
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from can_gateway.analysis.labels import UNLABELLED, read_labels
from can_gateway.analysis.segments import event_scores
from can_gateway.core.contracts import FaultCode
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase
from can_gateway.core.supervisor import SupervisorConfig
from can_gateway.core.supervisor_kernel import SupervisorKernel, supervise

BEFORE = SupervisorConfig(
    lag_samples=2, evidence_weight=1.0, travel_self_loop_scale=0.5, min_travel_s=SAMPLE_PERIOD_S
)
SHIPPED = SupervisorConfig()
# (label, configuration): the point chosen, then one part changed at a time, then the lag
CONFIGS: list[tuple[str, SupervisorConfig]] = [
    ("the tuning before (lag 2, weight 1, travel scale 0.5, no minimum)", BEFORE),
    ("shipped", SHIPPED),
    ("shipped, weight 1.0", replace(SHIPPED, evidence_weight=1.0)),
    ("shipped, weight 0.35", replace(SHIPPED, evidence_weight=0.35)),
    ("shipped, no minimum travel", replace(SHIPPED, min_travel_s=SAMPLE_PERIOD_S)),
    ("shipped, minimum travel 1.0 s", replace(SHIPPED, min_travel_s=1.0)),
    ("shipped, travel scale 0.5", replace(SHIPPED, travel_self_loop_scale=0.5)),
    ("shipped, minimum work 0.1 s", replace(SHIPPED, min_loading_s=0.1, min_unloading_s=0.1)),
    ("shipped, minimum work 0.5 s", replace(SHIPPED, min_loading_s=0.5, min_unloading_s=0.5)),
    ("shipped, minimum work 1.0 s", replace(SHIPPED, min_loading_s=1.0, min_unloading_s=1.0)),
    *[
        (f"shipped, lag {lag}", replace(SHIPPED, lag_samples=lag))
        for lag in (2, 3, 5, 8, 15, 20, 30)
    ],
]
_CODE = {Phase.TRAVEL: 0, Phase.LOADING: 1, Phase.UNLOADING: 2, Phase.UNKNOWN: 3}


def record_run(run: Any, work: Path, name: str) -> dict[str, np.ndarray]:
    """The supervisor's inputs per sample of one run replayed as a bus log, and the truth."""
    from can_gateway.adapters.logfile import read_frames
    from can_gateway.config import Settings
    from can_gateway.gateway.runtime import build_pipeline
    from can_gateway.replay import REPLAY_BATCH, replay_frames
    from can_gateway.sim.buslog import write_bus_log, write_truth_csv

    sim = run.simulate()
    log, truth = work / f"{name}.log", work / f"{name}.truth.csv"
    write_bus_log(sim, log)
    write_truth_csv(sim, truth)
    pipeline = build_pipeline(Settings(), None)
    supervisor = pipeline.supervisor
    step = supervisor.step
    seen: list[tuple[float, bool, list[float], bool, int]] = []

    def recording_step(
        t: float,
        probabilities: Any,
        inputs_valid: bool,
        input_fault: FaultCode = FaultCode.INPUT_INVALID,
    ) -> Any:
        given = probabilities is not None
        p = np.asarray(probabilities, dtype=float).reshape(-1).tolist() if given else [np.nan] * 3
        seen.append((t, given, p, inputs_valid, int(input_fault)))
        return step(t, probabilities, inputs_valid, input_fault)

    supervisor.step = recording_step  # type: ignore[method-assign]
    replay_frames(pipeline, read_frames(log), batch=REPLAY_BATCH)
    t = np.array([s[0] for s in seen])
    return {
        "t": t,
        "given": np.array([s[1] for s in seen]),
        "probs": np.array([s[2] for s in seen]),
        "valid": np.array([s[3] for s in seen]),
        "fault": np.array([s[4] for s in seen], dtype=np.int64),
        "truth": read_labels(truth).at(t),
    }


def decide(kernel: Any, rec: dict[str, np.ndarray], cfg: SupervisorConfig) -> dict[str, Any]:
    out = SupervisorKernel(cfg, kernel=kernel).run(
        rec["t"], rec["given"], rec["probs"], rec["valid"], rec["fault"]
    )
    t = np.array([d.t for d in out])
    phase = np.array([_CODE[d.phase] for d in out])
    raw = np.array([_CODE[d.raw_phase] for d in out])
    k = np.clip(np.searchsorted(rec["t"], t - 1e-7), 0, len(rec["t"]) - 1)
    truth = np.where(np.abs(rec["t"][k] - t) < 1e-6, rec["truth"][k], UNLABELLED)
    lab = truth != UNLABELLED
    y = truth[lab]
    return {
        "n": int(lab.sum()),
        "correct": int(np.sum(phase[lab] == y)),
        "raw_correct": int(np.sum(raw[lab] == y)),
        "events": event_scores(t[lab], y, phase[lab], SAMPLE_PERIOD_S),
    }


def pooled(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = sum(r["n"] for r in rows)
    ev = [r["events"] for r in rows]
    spurious = sum(e["spurious_work_segments"] for e in ev)
    f1 = [e["f1@50"] for e in ev if e["f1@50"] is not None]
    cycles = [e["y_cycles"] for e in ev if e["y_cycles"]["true"]]
    return {
        "accuracy": sum(r["correct"] for r in rows) / n,
        "raw_accuracy": sum(r["raw_correct"] for r in rows) / n,
        "spurious": spurious,
        "spurious_per_hour": spurious / (n * SAMPLE_PERIOD_S / 3600.0),
        "f1_50_median": float(np.median(f1)),
        "f1_50_worst": min(f1),
        "within_2pct": sum(abs(c["predicted"] - c["true"]) <= 0.02 * c["true"] for c in cycles),
        "runs": len(rows),
        "below_raw": sum(r["correct"] < r["raw_correct"] for r in rows),
    }


def main(argv: list[str] | None = None) -> int:
    from can_gateway.sim.splits import leave_out_split
    from can_gateway.train.leave_out import Plan

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("reports/supervisor_tuning.md"))
    parser.add_argument("--runs", type=int, default=None, help="at most this many training runs")
    args = parser.parse_args(argv)
    plan = Plan()
    split = leave_out_split(
        plan.held_out, n_train=plan.n_train, n_test=plan.n_test, cycles=plan.cycles, seed=plan.seed
    )
    from can_gateway.replay.jit import compiled_supervise

    kernel = compiled_supervise() or supervise
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="supervisor_tuning-") as tmp:
        records = [
            record_run(run, Path(tmp), f"train{i:02d}")
            for i, run in enumerate(split.train[: args.runs])
        ]
    results = []
    for label, cfg in CONFIGS:
        p = pooled([decide(kernel, rec, cfg) for rec in records])
        results.append((label, cfg, p))
        print(f"{label}: {p}", file=sys.stderr, flush=True)
    hours = sum(len(r["t"]) for r in records) * SAMPLE_PERIOD_S / 3600.0
    lines = [
        "# The supervisor's tuning on the study's training-domain runs",
        "",
        f"{len(records)} training-domain runs of the leave-domains-out study ({hours:.1f} machine "
        "hours), replayed as bus logs with the shipped default model; the supervisor's inputs "
        "decided again under each configuration (`tools/supervisor_tuning.py`). No test run.",
        "",
        "| configuration | lag | supervised | raw | spurious work segments (per hour) | F1@50 median / worst | Y cycles within 2 % | runs below raw |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, cfg, p in results:
        lines.append(
            f"| {label} | {cfg.lag_samples} ({cfg.lag_samples * 20} ms) | "
            f"{100 * p['accuracy']:.3f} % | {100 * p['raw_accuracy']:.3f} % | "
            f"{p['spurious']} ({p['spurious_per_hour']:.2f}) | "
            f"{p['f1_50_median']:.3f} / {p['f1_50_worst']:.3f} | {p['within_2pct']}/{p['runs']} | "
            f"{p['below_raw']} |"
        )
    lines += ["", f"Wall time {time.perf_counter() - started:.0f} s."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
