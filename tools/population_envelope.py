"""Fit the shipped model's input envelope on the documented population and measure the guard.

`--refit` fits `input_envelope` on can_gateway/train/population.py's fit runs
(random domains over every axis value + the 'hi' corners of the documented
ranges, their own seed stream) and writes it into the sidecar. Without it, the
sidecar is only measured. The measurement runs the guard (core/ood.py
OodGuard, on the signals as decoded: DBC-clipped and rounded) over test runs
whose seeds no fit run and no study run has:

- false alarms (values inside the documented ranges): the 'hi' corners of every
  class x sensors x site with the fastest carry (aggressive and smooth_fast
  drivers; long, short and V carries), machines drawn at random near the 'hi'
  corner, random domains, and the leave-domains-out study's test runs;
- detection (every pressure x3): the study's test runs, random domains, the
  'lo' corners (the machine that reads lowest, x3).

Shares are of working samples (core/ood.py working_mask). `--before` measures
another sidecar on the same runs, for a side-by-side report (the reports/ ones:
the sidecar before issue 28, `git show 9c8f458:models/crdnn_2bilstm_w25_domains.onnx.json`).
`--test-stream 0x287e6` draws the confirmation seeds instead.

    python tools/population_envelope.py [--refit] [--before OLD.onnx.json] \\
        --out reports/guard_population.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from can_gateway.core.ood import SIDECAR_KEY, InputEnvelope, OodGuard, working_mask
from can_gateway.core.signals import INPUT_SIGNALS
from can_gateway.paths import default_model
from can_gateway.train.leave_out import study_seeds, study_test_runs
from can_gateway.train.population import (
    CONFIRM_STREAM,
    TEST_STREAM,
    PopulationRun,
    as_decoded,
    fit_runs,
    guard_test_sets,
    population_envelope,
)

PRESSURES = [
    INPUT_SIGNALS.index(s)
    for s in ("BucketCylPressureDiff", "DriveCircuitPressureDiff", "BoomCylPressureDiff")
]
FALSE_ALARM_LIMIT = 0.005
DETECTION_LIMIT = 0.8


def ood_share(
    envelope: InputEnvelope, signals: np.ndarray, t: np.ndarray
) -> tuple[float, dict[str, int]]:
    """Share of working samples the guard calls out_of_distribution, and what fired (samples)."""
    guard = OodGuard(envelope)
    ood = np.zeros(len(t), dtype=bool)
    fired: dict[str, int] = {}
    rows = signals.tolist()
    for i, (ti, row) in enumerate(zip(t.tolist(), rows, strict=True)):
        state = guard.step(ti, row)
        if state.ood:
            ood[i] = True
            key = f"{state.signal} {state.check}"
            fired[key] = fired.get(key, 0) + 1
    working = working_mask(signals)
    return float(ood[working].mean()), fired


def measure(
    envelopes: dict[str, InputEnvelope], sets: dict[str, tuple[float, list[PopulationRun]]]
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, (scale, runs) in sets.items():
        rows = []
        for run in runs:
            sim = run.simulate()
            x = np.array(sim.signals, dtype=np.float64)
            x[:, PRESSURES] *= scale
            x = as_decoded(x)
            row: dict[str, Any] = {"run": run.name}
            for label, env in envelopes.items():
                share, fired = ood_share(env, x, sim.t)
                row[label] = {"share": share, "fired": fired}
            rows.append(row)
        out[name] = {"scale": scale, "runs": rows}
        print(f"{name}: {len(rows)} runs", file=sys.stderr, flush=True)
    return out


def summary(rows: list[dict[str, Any]], label: str, scale: float) -> str:
    shares = np.array([r[label]["share"] for r in rows])
    if scale == 1.0:
        bad = int(np.sum(shares > FALSE_ALARM_LIMIT))
        return f"worst {100 * shares.max():.2f} %, mean {100 * shares.mean():.3f} %, {bad} runs > 0.5 %"
    bad = int(np.sum(shares < DETECTION_LIMIT))
    return (
        f"min {100 * shares.min():.1f} %, median {100 * np.median(shares):.1f} %, {bad} runs < 80 %"
    )


def write(path: Path, report: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps(report, indent=1) + "\n")
    labels = report["envelopes"]
    lines = [
        "# The input-envelope guard on the documented population (`tools/population_envelope.py`)",
        "",
        "Share of working samples (core/ood.py `working_mask`) decided out_of_distribution by the "
        "guard (core/ood.py `OodGuard`) on the signals as the gateway decodes them (DBC-clipped, "
        f"rounded). Test seeds (stream {report['test_stream']:#x}) are shared with no fit run "
        "and no study run. Upper rows: values "
        "inside the documented ranges (a false alarm: > 0.5 % of a run's working samples); "
        "lower rows: every pressure x3 (detection: >= 80 %).",
        "",
        "| test set | runs | " + " | ".join(f"`{k}`: {v}" for k, v in labels.items()) + " |",
        "|---|---|" + "---|" * len(labels),
    ]
    for name, s in report["sets"].items():
        cells = [summary(s["runs"], label, s["scale"]) for label in labels]
        lines.append(f"| {name} | {len(s['runs'])} | " + " | ".join(cells) + " |")
    lines += ["", "Worst runs (false alarms: highest share; x3: lowest):", ""]
    for name, s in report["sets"].items():
        for label in labels:
            ranked = sorted(s["runs"], key=lambda run, lab=label: run[lab]["share"])
            r = ranked[-1] if s["scale"] == 1.0 else ranked[0]
            fired = ", ".join(f"{k} {v}" for k, v in sorted(r[label]["fired"].items())) or "-"
            lines.append(
                f"- {name}, `{label}`: {r['run']}: {100 * r[label]['share']:.2f} % ({fired})"
            )
    lines += ["", f"`{report['command']}`; wall time {report['wall_s']} s."]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sidecar", type=Path, default=Path(str(default_model()) + ".json"))
    parser.add_argument("--refit", action="store_true", help="fit the envelope and write it first")
    parser.add_argument("--before", type=Path, default=None, help="another sidecar to compare")
    parser.add_argument("--out", type=Path, default=Path("reports/guard_population.md"))
    parser.add_argument(
        "--test-stream",
        type=lambda v: int(v, 0),
        default=TEST_STREAM,
        help=f"seed stream of the test runs (default {TEST_STREAM:#x}; {CONFIRM_STREAM:#x}: the"
        " confirmation draw)",
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        sidecar = json.loads(args.sidecar.read_text())
        before = json.loads(args.before.read_text()) if args.before else None
    except (OSError, ValueError) as exc:
        print(f"population_envelope: {exc}", file=sys.stderr)
        return 2
    avoid = study_seeds()
    fits = fit_runs(avoid)
    if args.refit:
        sidecar[SIDECAR_KEY] = population_envelope(fits)
        # Same layout as model.write_sidecar: indent 2, key order kept.
        args.sidecar.write_text(json.dumps(sidecar, indent=2, sort_keys=False) + "\n")
        print(f"{args.sidecar}: input_envelope refitted", file=sys.stderr)
    envelopes = {}
    labels = {}
    if before is not None:
        envelopes["before"] = InputEnvelope.from_dict(before[SIDECAR_KEY])
        labels["before"] = before[SIDECAR_KEY]["fitted_on"]["source"]
    envelopes["now"] = InputEnvelope.from_dict(sidecar[SIDECAR_KEY])
    labels["now"] = sidecar[SIDECAR_KEY]["fitted_on"]["source"]
    sets = guard_test_sets(avoid | {r.seed for r in fits}, study_test_runs(), args.test_stream)
    command = [
        "python",
        "tools/population_envelope.py",
        *(argv if argv is not None else sys.argv[1:]),
    ]
    report = {
        "command": " ".join(command),
        "sidecar": str(args.sidecar),
        "test_stream": args.test_stream,
        "envelopes": labels,
        "sets": measure(envelopes, sets),
    }
    report["wall_s"] = round(time.perf_counter() - started, 1)
    write(args.out, report)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
