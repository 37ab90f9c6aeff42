"""The leave-domains-out test runs as a user meets them: bus logs through `replay`'s pipeline.

Re-creates the study's split (can_gateway/train/leave_out.py `Plan`, the same
seeds), writes every in-domain and out-of-domain test run as a candump log with
its truth.csv (missing frames left out, as the simulated ECUs dropped them),
replays each through the real pipeline (codec, E2E, timeouts, OOD guard,
supervisor: `can_gateway.analysis.evaluation`, what `can-gateway evaluate --log
--labels` runs) and pools the scores. With `--pressure-scale 3` it also runs
the foreign-scale check: every pressure x3, without and with a `calibrate`d
machine.toml. No torch.

    python tools/domain_eval.py --model models/NAME.onnx --out reports/domains_replay.md
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from can_gateway.analysis.evaluation import Decisions, replay_decisions, score
from can_gateway.analysis.labels import read_labels
from can_gateway.config import Settings, load_settings
from can_gateway.core.ood import working_mask
from can_gateway.core.signals import INPUT_SIGNALS
from can_gateway.sim.buslog import write_bus_log, write_truth_csv

PRESSURES = [
    INPUT_SIGNALS.index(s)
    for s in ("BucketCylPressureDiff", "DriveCircuitPressureDiff", "BoomCylPressureDiff")
]


def evaluate_run(
    sim: Any, work: Path, name: str, model: str | None, config: Path | None = None
) -> dict[str, Any]:
    log, truth = work / f"{name}.log", work / f"{name}.truth.csv"
    if not log.exists():
        write_bus_log(sim, log)
        write_truth_csv(sim, truth)
    settings = load_settings(config) if config is not None else Settings()
    decisions = replay_decisions(log, settings, model)
    result = score(decisions, read_labels(truth))
    result["regen_while_ood"] = int(np.sum(decisions.ood & decisions.regen))
    result["regen_decisions"] = int(decisions.regen.sum())
    result["ood_decisions"] = int(decisions.ood.sum())
    result["working_ood_share"] = _working_ood_share(sim, decisions)
    return result


def _working_ood_share(sim: Any, decisions: Decisions) -> float | None:
    """Share of working samples (core/ood.py's label-free definition) that are out_of_distribution."""
    k = np.clip(np.round((decisions.t - sim.t[0]) / 0.02).astype(int), 0, len(sim.t) - 1)
    working = np.asarray(working_mask(sim.signals), dtype=bool)[k]
    return float(decisions.ood[working].mean()) if working.any() else None


def pooled(rows: list[dict[str, Any]]) -> dict[str, Any]:
    cm = np.sum([np.asarray(r["confusion"]) for r in rows], axis=0)
    n = int(cm.sum())
    raw_correct = sum(r["raw_accuracy"] * r["samples"]["labelled"] for r in rows)
    return {
        "runs": len(rows),
        "samples": n,
        "accuracy": float(np.trace(cm[:, :3]) / n),
        "raw_accuracy": float(raw_correct / n),
        "unknown_share": float(cm[:, 3].sum() / n),
        "direct_loading_unloading": int(sum(r["direct_loading_unloading"] for r in rows)),
        "ood_share": float(np.mean([r["ood_share"] for r in rows])),
        "worst_working_ood_share": max(
            (r["working_ood_share"] for r in rows if r.get("working_ood_share") is not None),
            default=None,
        ),
        "regen_while_ood": int(sum(r["regen_while_ood"] for r in rows)),
        "supervised_not_worse_runs": int(sum(r["accuracy"] >= r["raw_accuracy"] for r in rows)),
        "events": pooled_events(rows),
    }


def pooled_events(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The event scores (analysis/segments.py) over runs: cycle counts, spurious segments per
    machine hour, and F1@50 / edit score as median and worst run."""
    ev = [r["events"] for r in rows]
    true = [e["y_cycles"]["true"] for e in ev]
    pred = [e["y_cycles"]["predicted"] for e in ev]
    errors = [abs(p - t) / t for p, t in zip(pred, true, strict=True) if t]
    hours = sum(r["samples"]["labelled"] for r in rows) * 0.02 / 3600.0
    spurious = sum(e["spurious_work_segments"] for e in ev)
    f1 = [e["f1@50"] for e in ev if e["f1@50"] is not None]
    edit = [e["edit_score"] for e in ev if e["edit_score"] is not None]
    abs_err = [
        e["y_cycles"]["cycle_time_error_s"]["median_abs"]
        for e in ev
        if e["y_cycles"]["cycle_time_error_s"]["median_abs"] is not None
    ]
    return {
        "y_cycles_true": int(sum(true)),
        "y_cycles_predicted": int(sum(pred)),
        "runs_within_2pct": int(sum(err <= 0.02 for err in errors)),
        "worst_cycle_count_error": max(errors) if errors else None,
        "spurious_work_segments": int(spurious),
        "spurious_per_hour": spurious / hours if hours else None,
        "f1_50_median": float(np.median(f1)) if f1 else None,
        "f1_50_worst": min(f1) if f1 else None,
        "edit_median": float(np.median(edit)) if edit else None,
        "cycle_time_abs_error_median_s": float(np.median(abs_err)) if abs_err else None,
    }


def main(argv: list[str] | None = None) -> int:
    from can_gateway.train.leave_out import Plan

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", default=None, help="model to evaluate (default: the shipped one)"
    )
    parser.add_argument("--out", type=Path, default=Path("reports/domains_replay.md"))
    parser.add_argument("--work", type=Path, default=None, help="keep the logs here")
    parser.add_argument("--runs", type=int, default=None, help="at most this many runs per set")
    parser.add_argument("--pressure-scale", type=float, default=3.0)
    parser.add_argument("--scale-runs", type=int, default=3)
    parser.add_argument(
        "--corner-runs",
        type=int,
        default=12,
        help="also replay this many stress runs at the 'hi' corner of the documented ranges"
        " (can_gateway/train/population.py corner_stress_runs; 0: none)",
    )
    args = parser.parse_args(argv)
    from can_gateway.sim.splits import leave_out_split

    plan = Plan()
    split = leave_out_split(
        plan.held_out, n_train=plan.n_train, n_test=plan.n_test, cycles=plan.cycles, seed=plan.seed
    )
    sets = {
        "in domain": list(split.in_domain[: plan.n_in_domain]),
        "out of domain": list(split.test),
    }
    if args.corner_runs:
        from can_gateway.train.leave_out import study_seeds, study_test_runs
        from can_gateway.train.population import corner_stress_runs, seeds_tests_avoid

        sets["stress: 'hi' corners, fastest carry"] = list(
            corner_stress_runs(
                seeds_tests_avoid(study_seeds()), study_test_runs(), args.corner_runs
            )
        )
    work = args.work or Path(tempfile.mkdtemp(prefix="domain_eval-"))
    work.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    report: dict[str, Any] = {"model": args.model or "default", "sets": {}}
    for set_name, runs in sets.items():
        rows = []
        tag = set_name.split(":")[0].replace(" ", "_")
        for i, run in enumerate(runs[: args.runs]):
            sim = run.simulate()
            r = evaluate_run(sim, work, f"{tag}{i:02d}", args.model)
            r["domain"] = run.domain.name
            r["held_out"] = [list(p) for p in getattr(run, "held_out", ())]
            rows.append(r)
            print(
                f"{set_name} {i:02d} {run.domain.name}: raw {r['raw_accuracy']:.4f} sup {r['accuracy']:.4f} "
                f"ood {r['ood_share']:.4f} LU {r['direct_loading_unloading']}",
                file=sys.stderr,
                flush=True,
            )
        report["sets"][set_name] = {"pooled": pooled(rows), "runs": rows}
    if args.pressure_scale:
        report["scaled"] = scaled_check(
            sets, work, args.model, args.pressure_scale, args.scale_runs
        )
    report["wall_s"] = round(time.perf_counter() - started, 1)
    write(args.out, report)
    return 0


def scaled_check(
    sets: dict[str, list[Any]], work: Path, model: str | None, factor: float, n: int
) -> dict[str, Any]:
    """Every pressure x factor: OOD without calibration; accuracy after `calibrate`."""
    import subprocess

    out: dict[str, Any] = {"factor": factor, "runs": []}
    runs = sets["in domain"][: (n + 1) // 2] + sets["out of domain"][: n // 2]
    for run in runs:
        sim = run.simulate()
        sim.signals[:, PRESSURES] *= factor
        name = f"scaled{factor:g}x-seed{run.seed}"  # logs are cached in `work` by name
        plain = evaluate_run(sim, work, name, model)
        toml = work / f"{name}.toml"
        cmd = [
            sys.executable,
            "-m",
            "can_gateway",
            "calibrate",
            str(work / f"{name}.log"),
            "--out",
            str(toml),
        ]
        if model:
            cmd += ["--model", model]
        done = subprocess.run(cmd, capture_output=True, text=True)
        calibrated = evaluate_run(sim, work, name, model, toml) if done.returncode == 0 else None
        out["runs"].append(
            {
                "domain": run.domain.name,
                "without": {
                    k: plain[k]
                    for k in (
                        "accuracy",
                        "raw_accuracy",
                        "ood_share",
                        "working_ood_share",
                        "regen_while_ood",
                        "regen_decisions",
                    )
                },
                "calibrate": done.stderr.strip().splitlines()[-1:] if done.returncode else "ok",
                "with": None
                if calibrated is None
                else {
                    k: calibrated[k]
                    for k in ("accuracy", "raw_accuracy", "ood_share", "direct_loading_unloading")
                },
            }
        )
    return out


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.2f} %"


def write(path: Path, report: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps(report, indent=1) + "\n")
    lines = [
        f"# Study test runs replayed as bus logs (`{report['model']}`)",
        "",
        "Each run written as a candump log (missing frames left out) and replayed through the real "
        "pipeline, as `can-gateway evaluate --log --labels` does (`tools/domain_eval.py`).",
        "",
        "| set | runs | samples | raw | supervised | supervised >= raw (runs) | unknown | out_of_distribution | worst run: out_of_distribution of working samples | loading<->unloading sequences |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in report["sets"].items():
        p = s["pooled"]
        lines.append(
            f"| {name} | {p['runs']} | {p['samples']} | {_pct(p['raw_accuracy'])} | {_pct(p['accuracy'])} | "
            f"{p['supervised_not_worse_runs']}/{p['runs']} | {_pct(p['unknown_share'])} | {_pct(p['ood_share'])} | "
            f"{_pct(p.get('worst_working_ood_share'))} | "
            f"{p['direct_loading_unloading']} |"
        )
    lines += [
        "",
        "Events (`evaluate`'s `events`, analysis/segments.py; Y cycles by core/cycles.py on the "
        "labels and on the output):",
        "",
        "| set | Y cycles true / output | runs within 2 % | worst run | spurious work segments (per machine hour) | F1@50 median / worst | edit median | cycle time abs. error median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in report["sets"].items():
        e = s["pooled"]["events"]
        worst = e["worst_cycle_count_error"]
        f1m, f1w = e["f1_50_median"], e["f1_50_worst"]
        err = e["cycle_time_abs_error_median_s"]
        edit = e["edit_median"]
        lines.append(
            f"| {name} | {e['y_cycles_true']} / {e['y_cycles_predicted']} | "
            f"{e['runs_within_2pct']}/{s['pooled']['runs']} | "
            f"{'-' if worst is None else f'{100 * worst:.1f} %'} | "
            f"{e['spurious_work_segments']} ({e['spurious_per_hour']:.2f}) | "
            f"{'-' if f1m is None else f'{f1m:.3f}'} / {'-' if f1w is None else f'{f1w:.3f}'} | "
            f"{'-' if edit is None else f'{edit:.1f}'} | "
            f"{'-' if err is None else f'{err:.2f} s'} |"
        )
    if "scaled" in report:
        sc = report["scaled"]
        lines += [
            "",
            f"Every pressure x{sc['factor']:g}:",
            "",
            "| domain | OOD share of working samples (no calibration) | regen while OOD | regen at all | accuracy without | accuracy after calibrate |",
            "|---|---|---|---|---|---|",
        ]
        for r in sc["runs"]:
            w = r["with"]
            lines.append(
                f"| {r['domain']} | {_pct(r['without']['working_ood_share'])} | {r['without']['regen_while_ood']} | "
                f"{r['without'].get('regen_decisions', '-')} | "
                f"{_pct(r['without']['accuracy'])} | {_pct(w['accuracy']) if w else r['calibrate']} |"
            )
    lines += ["", f"Wall time {report['wall_s']} s."]
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
