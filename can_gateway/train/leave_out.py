"""The leave-domains-out study (issue 14) and the default model trained on the randomised simulator.

What belongs here: the experiment's plan (which axis values are held out, how
many domains, runs and cycles), running it (simulate, train with
train/study.py, score in domain and out of domain, raw and supervised), and
writing its report (`reports/domains.json`, `reports/domains.md`) and model
checkpoint. The split itself is sim/splits.py's `leave_out_split`, which
refuses any split that would put a held-out value into training.

Stages, each its own model so the report says what each one saw:

1. `study`: trained on the training domains only (every held-out value kept
   out); scored on in-domain runs (the training domains, fresh seeds) and on
   out-of-domain runs (each with at least one held-out value).
2. `ship` (optional, `--ship`): the study model fine-tuned on runs drawn from
   every axis value; scored on fresh runs from every value (in domain for it).
   The study's out-of-domain figures are then the estimate for a machine it
   has not seen; the card says so.

    python -m can_gateway.train.leave_out --out reports --runs-dir runs/domains [--ship]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from can_gateway.paths import DEFAULT_MODEL_NAME
from can_gateway.train.study import (
    NamedRecording,
    StudyModel,
    pooled,
    score_recording,
    torch_predictor,
    train_on,
)

# The study stage's export (shipped for comparison); the ship stage's is the default model.
STUDY_MODEL_NAME = "crdnn_2bilstm_w25_leaveout"

HELD_OUT: dict[str, tuple[str, ...]] = {
    "machine_class": ("large",),
    "sensors": ("poor",),
    "site": ("soft",),
    "drivers": ("hesitant",),
    "variants": ("levelling",),
}


@dataclass(frozen=True)
class Plan:
    held_out: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(HELD_OUT))
    n_train: int = 28  # training domains (the last `n_val` of them validate)
    n_val: int = 4
    n_test: int = 15  # out-of-domain runs
    n_in_domain: int = 10  # in-domain test runs
    cycles: int = 20  # work units per run
    seed: int = 1
    arch: str = "crdnn_2bilstm"
    window: int = 25
    epochs: int = 8
    patience: int = 3
    lr: float = 1e-3
    train_stride: int = 3  # neighbouring windows at 50 Hz are near copies
    threads: int = 1  # two torch threads spin and lose on a shared 2-core box
    ship_runs: int = 16  # --ship: runs from every axis value to fine-tune on
    ship_epochs: int = 4
    ship_lr: float = 3e-4
    ship_test_runs: int = 10

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _recordings(runs: Sequence[Any], tag: str) -> list[NamedRecording]:
    from can_gateway.train.dataset import Recording

    out = []
    for i, run in enumerate(runs):
        sim = run.simulate()
        domain = run.domain.to_json() | {
            "seed": run.seed,
            "held_out": [list(p) for p in getattr(run, "held_out", ())],
        }
        out.append(NamedRecording(f"{tag}{i:02d}", Recording.from_simulation(sim), domain))
    return out


def training_envelope(recordings: Sequence[NamedRecording], source: str) -> dict[str, Any]:
    """The sidecar's input_envelope: what the model was trained on (recordings joined end to end)."""
    from can_gateway.core.ood import POPULATION_ENVELOPE, fit_envelope

    signals = np.concatenate([r.recording.signals for r in recordings])
    return fit_envelope(
        signals,
        config=POPULATION_ENVELOPE,
        source=f"{source}: {len(recordings)} runs, {len(signals)} samples",
    )


def _score(model: StudyModel, group: Sequence[NamedRecording]) -> dict[str, Any]:
    return _score_with(torch_predictor(model.model), model.spec, group, model.per_sample)


def _score_with(
    predict: Any, spec: Any, group: Sequence[NamedRecording], per_sample: bool = False
) -> dict[str, Any]:
    """Raw and supervised metrics per recording and pooled, with any predictor."""
    rows = []
    for r in group:
        m = score_recording(predict, spec, r.recording, per_sample=per_sample)
        rows.append({"name": r.name, "domain": r.domain, **m})
    return {"pooled": pooled(rows), "runs": rows}


def _by_axis(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Out-of-domain figures per held-out axis (runs that hold out exactly that axis)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        axes = sorted({a for a, _ in row["domain"]["held_out"]})
        key = axes[0] if len(axes) == 1 else "all held out together"
        groups.setdefault(key, []).append(row)
    return {k: pooled(v) for k, v in sorted(groups.items())}


def _shipped_envelope() -> dict[str, Any]:
    """The shipped model's envelope: the documented population's, not its training runs'
    (issue 28: a machine at the edge of the documented ranges left the envelope of 38 runs);
    can_gateway/train/population.py, on seeds the study never uses."""
    from can_gateway.train.population import fit_runs, population_envelope

    return population_envelope(fit_runs(study_seeds()))


def study_seeds() -> set[int]:
    """Every seed of the study and its ship stage (the guard's population never reuses one)."""
    plan = Plan()
    split = split_of(plan)
    used = {r.seed for r in (*split.train, *split.test, *split.in_domain)}
    return used | {r.seed for r in ship_runs(plan, used)}


def study_test_runs() -> list[tuple[Any, int]]:
    """The study's test runs as (domain, seed): its in-domain ones, then the held-out ones."""
    plan = Plan()
    split = split_of(plan)
    return [(r.domain, r.seed) for r in (*split.in_domain[: plan.n_in_domain], *split.test)]


def split_of(plan: Plan) -> Any:
    """The plan's leave-out split (sim/splits.py; deterministic in the plan's seed)."""
    from can_gateway.sim.splits import leave_out_split

    return leave_out_split(
        plan.held_out,
        n_train=plan.n_train,
        n_test=plan.n_test,
        cycles=plan.cycles,
        seed=plan.seed,
    )


def _train(
    plan: Plan,
    train: Sequence[NamedRecording],
    val: Sequence[NamedRecording],
    lr: float,
    epochs: int,
    init_state: dict[str, Any] | None,
    progress: bool,
) -> StudyModel:
    return train_on(
        train,
        val,
        arch=plan.arch,
        window=plan.window,
        lr=lr,
        max_epochs=epochs,
        patience=plan.patience,
        train_stride=plan.train_stride,
        threads=plan.threads,
        init_state=init_state,
        progress=progress,
    )


def _save(
    path: Path,
    plan: Plan,
    model: StudyModel,
    training: dict[str, Any],
    metrics: dict[str, Any],
    train: Sequence[NamedRecording],
    source: str,
    input_envelope: dict[str, Any] | None = None,
) -> Path:
    """Save a stage's checkpoint with `input_envelope` (default: that of its training runs)."""
    from can_gateway.train.export import save_checkpoint
    from can_gateway.train.models import ModelConfig

    return save_checkpoint(
        path,
        model.model,
        ModelConfig(arch=plan.arch, window=plan.window),
        model.spec,
        training,
        metrics,
        input_envelope=input_envelope or training_envelope(train, source),
    )


def run_study(plan: Plan, runs_dir: Path, progress: bool = True) -> dict[str, Any]:

    started = time.perf_counter()
    split = split_of(plan)
    train_all = _recordings(split.train, "train")
    train, val = train_all[: -plan.n_val], train_all[-plan.n_val :]
    in_domain = _recordings(split.in_domain[: plan.n_in_domain], "in")
    out_domain = _recordings(split.test, "ood")
    simulated_s = time.perf_counter() - started
    _log(
        progress,
        f"simulated {len(train_all) + len(in_domain) + len(out_domain)} runs in {simulated_s:.0f} s",
    )
    model = _train(plan, train, val, plan.lr, plan.epochs, None, progress)
    _log(
        progress, f"study model: {len(model.result.history)} epochs, best {model.result.best_epoch}"
    )
    scores = {"in_domain": _score(model, in_domain), "out_of_domain": _score(model, out_domain)}
    scores["out_of_domain_by_axis"] = _by_axis(scores["out_of_domain"]["runs"])
    description = {
        "source": "can_gateway.sim.simulate_domain (domain-randomised wheel-loader simulator, 50 Hz)",
        "plan": plan.to_dict(),
        "held_out": {k: list(v) for k, v in plan.held_out.items()},
        **model.description,
    }
    training = model.result.record(description)
    metrics = {k: v["pooled"] for k, v in scores.items() if "pooled" in v}
    runs_dir.mkdir(parents=True, exist_ok=True)
    ckpt = _save(
        runs_dir / "study.ckpt", plan, model, training, metrics, train, "study training domains"
    )
    result: dict[str, Any] = {
        "plan": plan.to_dict(),
        "study": {
            "checkpoint": str(ckpt),
            "epochs_run": len(model.result.history),
            "best_epoch": model.result.best_epoch,
            "cpu_seconds": round(model.result.cpu_seconds, 1),
            "seconds": round(model.result.seconds, 1),
            "history": model.result.history,
            "train_runs": [r.domain for r in train],
            "validation_runs": [r.domain for r in val],
            **scores,
        },
        "wall_s": round(time.perf_counter() - started, 1),
    }
    result["_model"] = model
    result["_train"] = train_all
    return result


def ship_runs(plan: Plan, used: set[int]) -> list[Any]:
    """The every-value runs of the ship stage (fine-tuning, then testing): seeds not in `used`."""
    from can_gateway.sim.domains import random_domain
    from can_gateway.sim.splits import DomainRun

    rng = np.random.default_rng(np.random.SeedSequence([plan.seed, 0x5417]))
    seeds: list[int] = []
    while len(seeds) < plan.ship_runs + plan.ship_test_runs:
        s = int(rng.integers(0, 2**31 - 1))
        if s not in used and s not in seeds:
            seeds.append(s)
    return [DomainRun(random_domain(rng), s, plan.cycles) for s in seeds]


def finish(
    plan: Plan,
    runs_dir: Path,
    models_dir: Path,
    name: str,
    stage: str = "ship",
    refit_envelope: bool = False,
) -> dict[str, Any]:
    """Export a stage's checkpoint (ship or study) as models/NAME, adding the input envelope
    if the checkpoint predates it (or `refit_envelope`): the study's of its training runs,
    the ship stage's of the documented population (_shipped_envelope)."""
    import torch

    from can_gateway.train.export import export_bundle

    if stage not in ("ship", "study"):
        raise ValueError(f"stage must be ship or study, got {stage!r}")
    ckpt_path = runs_dir / f"{stage}.ckpt"
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    if refit_envelope or not ckpt.get("input_envelope"):
        if stage == "ship":
            ckpt["input_envelope"] = _shipped_envelope()
        else:
            train = _recordings(split_of(plan).train, "train")[: -plan.n_val]
            ckpt["input_envelope"] = training_envelope(train, "study training domains")
        torch.save(ckpt, ckpt_path)
    models_dir.mkdir(
        parents=True, exist_ok=True
    )  # export_bundle takes a missing dir for a file name
    return export_bundle(ckpt_path, models_dir, name)


def run_ship(
    plan: Plan, study: dict[str, Any], runs_dir: Path, progress: bool = True
) -> dict[str, Any]:
    """Fine-tune the study model on runs from every axis value; score on fresh such runs."""

    used = {int(r.domain["seed"]) for r in study["_train"]}
    runs = ship_runs(plan, used)
    extra = _recordings(runs[: plan.ship_runs], "all")
    test = _recordings(runs[plan.ship_runs :], "alltest")
    base: StudyModel = study["_model"]
    train_all: list[NamedRecording] = study["_train"]
    train = train_all[: -plan.n_val] + extra[:-2]
    val = train_all[-plan.n_val :] + extra[-2:]
    model = _train(
        plan, train, val, plan.ship_lr, plan.ship_epochs, base.model.state_dict(), progress
    )
    scores = {"every_value": _score(model, test)}
    description = {
        "source": "can_gateway.sim.simulate_domain (domain-randomised wheel-loader simulator, 50 Hz)",
        "plan": plan.to_dict(),
        "stage": "study model fine-tuned on runs from every axis value",
        **model.description,
    }
    training = model.result.record(description)
    metrics = {
        "every_value": scores["every_value"]["pooled"],
        "study_in_domain": study["study"]["in_domain"]["pooled"],
        "study_out_of_domain": study["study"]["out_of_domain"]["pooled"],
    }
    ckpt = _save(
        runs_dir / "ship.ckpt",
        plan,
        model,
        training,
        metrics,
        train,
        "study domains + every-value runs",
        _shipped_envelope(),
    )
    return {
        "checkpoint": str(ckpt),
        "epochs_run": len(model.result.history),
        "best_epoch": model.result.best_epoch,
        "cpu_seconds": round(model.result.cpu_seconds, 1),
        "history": model.result.history,
        **scores,
    }


def resume_study(plan: Plan, runs_dir: Path, out: Path) -> dict[str, Any]:
    """A finished study stage (RUNS/study.ckpt, OUT's report) back in memory, for `run_ship`."""
    from can_gateway.train.export import load_checkpoint

    model, _, spec, _ = load_checkpoint(runs_dir / "study.ckpt")
    result: dict[str, Any] = json.loads((out / f"{report_stem(plan.arch)}.json").read_text())

    def study_part(d: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in d.items() if not k.startswith("ship_")}

    if study_part(result["plan"]) != study_part(json.loads(json.dumps(plan.to_dict()))):
        raise ValueError(f"{out}: the study report was made with another plan")
    result["plan"] = plan.to_dict()  # the ship stage's settings as run now
    result["_model"] = StudyModel(model, spec, None, {})
    result["_train"] = _recordings(split_of(plan).train, "train")
    return result


def onnx_predictor(path: Path) -> Any:
    """Windows -> probabilities with an exported model through onnxruntime, as the gateway."""
    from can_gateway.adapters.scorer import open_scorer, predict_batched

    scorer = open_scorer(path)
    return lambda x: predict_batched(scorer, np.ascontiguousarray(x, dtype=np.float32))


def rescore(plan: Plan, out: Path, study_model: Path, ship_model: Path | None) -> dict[str, Any]:
    """Score the exported models again on the report's own test runs (no training): after a
    change of the supervisor, the figures of the same models on the same runs."""
    from can_gateway.core.supervisor import SupervisorConfig
    from can_gateway.model import load_model_bundle

    result: dict[str, Any] = json.loads((out / f"{report_stem(plan.arch)}.json").read_text())
    split = split_of(plan)
    started = time.perf_counter()

    def score(model_path: Path, group: Sequence[NamedRecording]) -> dict[str, Any]:
        bundle = load_model_bundle(model_path)
        return _score_with(onnx_predictor(bundle.onnx_path), bundle.spec, group)

    study = result["study"]
    study["in_domain"] = score(study_model, _recordings(split.in_domain[: plan.n_in_domain], "in"))
    study["out_of_domain"] = score(study_model, _recordings(split.test, "ood"))
    study["out_of_domain_by_axis"] = _by_axis(study["out_of_domain"]["runs"])
    if ship_model is not None and "ship" in result:
        train_all = _recordings(split.train, "train")
        used = {int(r.domain["seed"]) for r in train_all}
        test = _recordings(ship_runs(plan, used)[plan.ship_runs :], "alltest")
        result["ship"]["every_value"] = score(ship_model, test)
    result["rescored"] = {
        "date": time.strftime("%Y-%m-%d"),
        "supervisor_lag_samples": SupervisorConfig().lag_samples,
        "study_model": str(study_model),
        "ship_model": str(ship_model) if ship_model is not None else None,
        "wall_s": round(time.perf_counter() - started, 1),
    }
    return result


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def report_stem(arch: str) -> str:
    """`domains` for the default architecture's study, `domains_ARCH` for another one's."""
    return "domains" if arch == Plan.arch else f"domains_{arch}"


def write_report(out: Path, result: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    stem = report_stem(result["plan"]["arch"])
    public = {k: v for k, v in result.items() if not k.startswith("_")}
    (out / f"{stem}.json").write_text(json.dumps(public, indent=1, default=str) + "\n")
    plan = result["plan"]
    study = result["study"]
    lines = [
        "# Leave-domains-out study (issue 14)",
        "",
        f"Model `{plan['arch']}` window {plan['window']}, trained on {plan['n_train'] - plan['n_val']} "
        f"simulated domains ({plan['cycles']} work units each), validated on {plan['n_val']} more, "
        f"{study['epochs_run']} epochs (best {study['best_epoch']}), {study['cpu_seconds']:.0f} CPU s.",
        "Held out of training (never drawn for a training or validation run; sim/splits.py checks it): "
        + "; ".join(f"{axis} {', '.join(v)}" for axis, v in plan["held_out"].items())
        + ".",
        "Out-of-domain runs hold out one axis each, then all axes together; in-domain runs are the "
        "training domains with fresh seeds. Scored here from the simulated arrays with the "
        "phase supervisor (`can_gateway/train/study.py`); the same runs replayed as bus logs "
        "through `can-gateway evaluate` are in the README's model card.",
    ]
    if "rescored" in result:
        r = result["rescored"]
        lines.append(
            f"Rescored {r['date']} (no training): the exported models `{Path(r['study_model']).name}`"
            + (f" and `{Path(r['ship_model']).name}`" if r.get("ship_model") else "")
            + f" through onnxruntime on the same runs, supervisor at lag {r['supervisor_lag_samples']}"
            " samples (`--rescore`)."
        )
    lines += [
        "",
        "| test set | runs | samples | raw accuracy | supervised | supervised >= raw (every run) | unknown | loading<->unloading (raw samples / supervised sequences) |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def row(name: str, p: dict[str, Any]) -> str:
        return (
            f"| {name} | {p['recordings']} | {p['samples']} | {_pct(p['raw_accuracy'])} | "
            f"{_pct(p['accuracy'])} | {'yes' if p['supervised_not_worse'] else 'no'} | "
            f"{_pct(p['unknown_share'])} | {p['raw_loading_unloading']} / {p['direct_loading_unloading']} |"
        )

    lines.append(row("in domain", study["in_domain"]["pooled"]))
    lines.append(row("out of domain (all)", study["out_of_domain"]["pooled"]))
    for axis, p in study["out_of_domain_by_axis"].items():
        lines.append(row(f"out of domain: {axis}", p))
    if "ship" in result:
        ship = result["ship"]
        lines += [
            "",
            f"Shipped model: the study model fine-tuned {ship['epochs_run']} epochs (best "
            f"{ship['best_epoch']}) on {plan['ship_runs']} more runs drawn from every axis value "
            "(the held-out values included), scored on fresh runs of every value:",
            "",
            "| test set | runs | samples | raw accuracy | supervised | supervised >= raw (every run) | unknown | loading<->unloading (raw samples / supervised sequences) |",
            "|---|---|---|---|---|---|---|---|",
            row("every value (in domain for it)", ship["every_value"]["pooled"]),
        ]
    lines += [
        "",
        "Per run (out of domain):",
        "",
        "| run | domain | held out | raw | supervised |",
        "|---|---|---|---|---|",
    ]
    for r in study["out_of_domain"]["runs"]:
        held = ", ".join(f"{a}={v}" for a, v in r["domain"]["held_out"])
        d = r["domain"]
        name = f"{d['machine_class']}/{d['sensors']}/{d['site']}/{'+'.join(d['drivers'])}/{'+'.join(d['variants'])}"
        lines.append(
            f"| {r['name']} | {name} | {held} | {_pct(r['raw_accuracy'])} | {_pct(r['accuracy'])} |"
        )
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")


def write_comparison(out: Path, other: str) -> Path | None:
    """`domains_compare.md`: the default model's study and `other`'s side by side (same split),
    raw and supervised, in domain and out of domain; None when either report is missing."""
    paths = [out / f"{report_stem(Plan.arch)}.json", out / f"{report_stem(other)}.json"]
    if not all(p.is_file() for p in paths):
        return None
    base, alt = (json.loads(p.read_text()) for p in paths)
    names = [base["plan"]["arch"], alt["plan"]["arch"]]
    lines = [
        f"# Leave-domains-out: {names[0]} (windowed) and {names[1]} side by side",
        "",
        "Same plan and split (sim/splits.py, seed "
        f"{base['plan']['seed']}), the study stage of each (trained without the held-out values); "
        "accuracy over every sample that has a window (the streaming model: the same samples, "
        "its state carried through the whole run). Reports: "
        f"`{paths[0].name}`, `{paths[1].name}`.",
        "",
        f"| test set | samples | {names[0]} raw | {names[0]} supervised | {names[1]} raw | "
        f"{names[1]} supervised | L<->U raw / supervised ({names[0]}; {names[1]}) |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    groups = [("in domain", "in_domain"), ("out of domain (all)", "out_of_domain")]
    rows = [
        (label, base["study"][key]["pooled"], alt["study"][key]["pooled"]) for label, key in groups
    ]
    for axis, p in base["study"]["out_of_domain_by_axis"].items():
        q = alt["study"]["out_of_domain_by_axis"].get(axis)
        if q is not None:
            rows.append((f"out of domain: {axis}", p, q))
    for label, p, q in rows:
        lines.append(
            f"| {label} | {p['samples']} | {_pct(p['raw_accuracy'])} | {_pct(p['accuracy'])} | "
            f"{_pct(q['raw_accuracy'])} | {_pct(q['accuracy'])} | "
            f"{p['raw_loading_unloading']} / {p['direct_loading_unloading']}; "
            f"{q['raw_loading_unloading']} / {q['direct_loading_unloading']} |"
        )
    lines += [
        "",
        f"Training: {names[0]} {base['study']['epochs_run']} epochs, "
        f"{base['study']['cpu_seconds']:.0f} CPU s; {names[1]} {alt['study']['epochs_run']} epochs, "
        f"{alt['study']['cpu_seconds']:.0f} CPU s (one torch thread each).",
    ]
    path = out / "domains_compare.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _log(progress: bool, message: str) -> None:
    if progress:
        print(message, file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m can_gateway.train.leave_out", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", type=Path, default=Path("reports"))
    parser.add_argument("--runs-dir", type=Path, default=Path("runs/domains"))
    parser.add_argument("--ship", action="store_true", help="also fine-tune the model to ship")
    parser.add_argument("--epochs", type=int, default=Plan.epochs)
    parser.add_argument("--ship-epochs", type=int, default=Plan.ship_epochs)
    parser.add_argument(
        "--arch", default=Plan.arch, help="crdnn_2bilstm (default), crdnn_stream, ..."
    )
    parser.add_argument("--n-train", type=int, default=Plan.n_train)
    parser.add_argument("--cycles", type=int, default=Plan.cycles)
    parser.add_argument(
        "--smoke", action="store_true", help="tiny plan for CI (minutes -> seconds)"
    )
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument(
        "--export", metavar="NAME", default=None, help="export the ship model as MODELS/NAME"
    )
    parser.add_argument("--models-dir", type=Path, default=Path("models"))
    parser.add_argument(
        "--finish-only", action="store_true", help="no training: export an existing checkpoint"
    )
    parser.add_argument(
        "--stage", choices=("ship", "study"), default="ship", help="with --finish-only"
    )
    parser.add_argument(
        "--ship-only",
        action="store_true",
        help="the ship stage from a finished study (RUNS/study.ckpt and OUT's report)",
    )
    parser.add_argument(
        "--compare-only",
        action="store_true",
        help="no training: write OUT/domains_compare.md from OUT/domains.json and the --arch report",
    )
    parser.add_argument(
        "--rescore",
        action="store_true",
        help="no training: score the exported study and ship models (MODELS-DIR) again on the "
        "report's own test runs and rewrite OUT's report",
    )
    parser.add_argument(
        "--refit-envelope", action="store_true", help="with --finish-only: recompute the envelope"
    )
    args = parser.parse_args(argv)
    plan = Plan(
        epochs=args.epochs,
        arch=args.arch,
        n_train=args.n_train,
        cycles=args.cycles,
        ship_epochs=args.ship_epochs,
    )
    if args.smoke:
        plan = Plan(
            n_train=4,
            n_val=1,
            n_test=3,
            n_in_domain=2,
            cycles=2,
            epochs=1,
            arch=args.arch,
            ship_runs=3,
            ship_epochs=1,
            ship_test_runs=1,
        )
    if args.rescore:
        if plan.arch != Plan.arch:
            _log(True, f"--rescore scores the exported {Plan.arch} study and ship models only")
            return 2
        study_model = args.models_dir / f"{STUDY_MODEL_NAME}.onnx"
        ship_model = args.models_dir / f"{DEFAULT_MODEL_NAME}.onnx"
        result = rescore(plan, args.out, study_model, ship_model if ship_model.exists() else None)
        write_report(args.out, result)
        _log(not args.quiet, f"wrote {args.out / report_stem(plan.arch)}.md")
        return 0
    if args.compare_only:
        path = write_comparison(args.out, args.arch)
        if path is None:
            _log(True, f"{args.out} lacks domains.json or {report_stem(args.arch)}.json")
            return 1
        _log(not args.quiet, f"wrote {path}")
        return 0
    if args.finish_only:
        paths = finish(
            plan,
            args.runs_dir,
            args.models_dir,
            args.export or f"crdnn_{args.stage}",
            args.stage,
            refit_envelope=args.refit_envelope,
        )
        _log(not args.quiet, f"exported {paths['onnx']}")
        return 0
    if args.ship_only:
        result = resume_study(plan, args.runs_dir, args.out)
    else:
        result = run_study(plan, args.runs_dir, progress=not args.quiet)
        write_report(args.out, result)
    if args.ship or args.ship_only:
        result["ship"] = run_ship(plan, result, args.runs_dir, progress=not args.quiet)
        write_report(args.out, result)
    _log(not args.quiet, f"wrote {args.out / report_stem(plan.arch)}.md")
    if (args.ship or args.ship_only) and args.export:
        paths = finish(plan, args.runs_dir, args.models_dir, args.export)
        _log(not args.quiet, f"exported {paths['onnx']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
