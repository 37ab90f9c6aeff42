"""`adapt` without hand labels, measured: zero-shot, rule labels, pseudo-labels, true labels.

For each machine (a simulated domain with values held out of the study model's
training, train/leave_out.py HELD_OUT) one 60-unit recording: units 1-20 are
the log to adapt on (`adapt.log`, its `adapt.truth.csv` only for the "true
labels" row and the label-quality figures), units 21-60 the test log
(`test.log`, `test.truth.csv`), scored as `evaluate --log --labels` scores.
The development machines chose the selection thresholds; the test machines
are measured once with them.

    python tools/pseudo_label_eval.py --work runs/pseudo --set dev --out reports/adapt_pseudo_dev.md
    python tools/pseudo_label_eval.py --work runs/pseudo --set test --out reports/adapt_pseudo.md
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_gateway.sim.domains import Domain

REPO = Path(__file__).resolve().parents[1]
STUDY_MODEL = str(REPO / "models/crdnn_2bilstm_w25_leaveout.onnx")  # never saw a HELD_OUT value
ADAPT_UNITS, TEST_UNITS = 20, 40


@dataclass(frozen=True)
class Machine:
    name: str
    domain: Domain
    seed: int


CLASSIC = ("experienced", "aggressive", "untuned", "senior", "novice")
MACHINES: dict[str, tuple[Machine, ...]] = {
    # Development: the selection thresholds and the number of rounds were chosen on these.
    "dev": (
        Machine("dev-large-poor", Domain("large", "poor", "gravel", CLASSIC), 81),
        Machine(
            "dev-soft-hesitant",
            Domain(
                "medium",
                "typical",
                "soft",
                ("hesitant", "senior"),
                ("y", "redig", "truck_wait", "levelling"),
            ),
            82,
        ),
    ),
    # Test: measured once, with the thresholds fixed before.
    "test": (
        Machine("large-typical-soft", Domain("large", "typical", "soft", CLASSIC), 91),
        Machine(
            "medium-poor-loose-hesitant",
            Domain(
                "medium",
                "poor",
                "loose",
                ("hesitant", "experienced"),
                ("y", "redig", "truck_wait", "levelling"),
            ),
            92,
        ),
        Machine(
            "all-five-held-out",
            Domain("large", "poor", "soft", ("hesitant",), ("y", "redig", "levelling")),
            93,
        ),
    ),
}


def make_logs(m: Machine, work: Path) -> Path:
    """adapt.log / adapt.truth.csv (units 1-20), test.log / test.truth.csv (units 21-60)."""
    from can_gateway.sim.buslog import write_bus_log, write_truth_csv
    from can_gateway.sim.simulate import simulate_domain

    d = work / m.name
    if (d / "test.truth.csv").exists():
        return d
    d.mkdir(parents=True, exist_ok=True)
    sim = simulate_domain(m.domain, ADAPT_UNITS + TEST_UNITS, m.seed)
    cut = sim.cycles_info[ADAPT_UNITS].start
    for part, piece in (("adapt", sim.slice(0, cut)), ("test", sim.slice(cut, len(sim.t)))):
        write_bus_log(piece, d / f"{part}.log")
        write_truth_csv(piece, d / f"{part}.truth.csv")
    (d / "domain.json").write_text(
        json.dumps({"domain": m.domain.to_json(), "seed": m.seed}, indent=2) + "\n"
    )
    return d


APPROACHES = ("zero-shot", "rule labels", "pseudo-labels", "true labels")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "can_gateway", *args], capture_output=True, text=True, check=True
    )


def run_machine(m: Machine, work: Path, start: str, threads: int) -> dict[str, Any]:
    """The four rows of one machine: each model scored on test.log against test.truth.csv."""
    d = make_logs(m, work)
    rule = d / "rule.csv"
    if not rule.exists():
        _cli("label", str(d / "adapt.log"), "--out", str(rule), "--quiet")
    labels = {
        "rule labels": [str(rule)],
        "pseudo-labels": [],
        "true labels": [str(d / "adapt.truth.csv")],
    }
    out: dict[str, Any] = {
        "machine": m.name,
        "domain": m.domain.label(),
        "seed": m.seed,
        "rows": {},
    }
    for approach in APPROACHES:
        model, timing = start, None
        if approach != "zero-shot":
            target = d / approach.replace(" ", "_")
            args = ["adapt", "--log", str(d / "adapt.log"), "--out", str(target), "--from", start]
            for lab in labels[approach]:
                args += ["--labels", lab]
            if not (target / "adapt_report.json").exists():  # a run cut short starts again
                _cli(*args, "--threads", str(threads), "--quiet")
            report = json.loads((target / "adapt_report.json").read_text())
            timing = {"wall_s": report["wall_s"], "cpu_s": report["cpu_s"]}
            model = report["model"]
            if approach == "pseudo-labels":
                out["pseudo_labels"] = report["logs"][0]["pseudo_labels"]
        done = _cli(
            "evaluate", "--log", str(d / "test.log"), "--labels", str(d / "test.truth.csv"),
            "--model", model, "--json",
        )  # fmt: skip
        result = json.loads(done.stdout)
        out["rows"][approach] = {"accuracy": result["accuracy"], "time": timing}
        print(f"{m.name}: {approach} {100 * result['accuracy']:.2f} %", file=sys.stderr)
    return out


def write_report(path: Path, set_name: str, results: list[dict[str, Any]], start: str) -> None:
    lines = [
        f"# adapt without labels: {set_name} machines",
        "",
        f"Regenerate: `python tools/pseudo_label_eval.py --set {set_name} --work DIR --out {path}`.",
        f"Starting model `{Path(start).name}` (never saw a held-out value); each machine one 60-unit "
        "recording, units 1-20 to adapt on, 21-60 to test on (`evaluate --log --labels`, "
        "supervised accuracy, unknown counts as wrong).",
        "",
        "| machine (class/sensors/site/drivers/variants, seed) | "
        + " | ".join(APPROACHES)
        + " | pseudo - true | kept | adapt time (pseudo) |",
        "|---|" + "---:|" * (len(APPROACHES) + 3),
    ]
    for r in results:
        rows = r["rows"]
        acc = [f"{100 * rows[a]['accuracy']:.2f} %" for a in APPROACHES]
        gap = 100 * (rows["pseudo-labels"]["accuracy"] - rows["true labels"]["accuracy"])
        pl = r["pseudo_labels"]
        t = rows["pseudo-labels"]["time"]
        lines.append(
            f"| {r['machine']} ({r['domain']}, {r['seed']}) | "
            + " | ".join(acc)
            + f" | {gap:+.2f} | {100 * pl['kept'] / pl['samples']:.1f} % "
            f"| {t['cpu_s']:.0f} CPU s, {t['wall_s']:.0f} s wall |"
        )
    lines += [
        "",
        "Pseudo-labels, per machine: kept per class; left out per reason (all classes).",
        "",
    ]
    for r in results:
        pl = r["pseudo_labels"]
        kept = ", ".join(f"{k} {v}" for k, v in pl["kept_per_class"].items())
        left = ", ".join(f"{k} {sum(v.values())}" for k, v in pl["left_out_per_reason"].items())
        lines.append(f"- {r['machine']}: kept {kept}; left out {left}")
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True, help="logs and models go here")
    parser.add_argument("--set", choices=tuple(MACHINES), default="test")
    parser.add_argument("--out", type=Path, help="markdown report (and .json beside it)")
    parser.add_argument("--start", default=STUDY_MODEL)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    results = [run_machine(m, args.work, args.start, args.threads) for m in MACHINES[args.set]]
    if args.out is not None:
        write_report(args.out, args.set, results, args.start)
        args.out.with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
