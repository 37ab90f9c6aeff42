"""The phase supervisor against the model's raw arg-max (and a baseline supervisor), per data set.

    git show main:can_gateway/core/supervisor.py > /tmp/old_supervisor.py   # optional baseline
    .venv/bin/python benchmarks/supervisor_eval.py [--model M] [--baseline /tmp/old_supervisor.py]
        [--sets tune|test] [--cycles 30] [--speed]

Simulates each data set, scores its windows with the ONNX model (onnxruntime, as
`can-gateway evaluate`), runs the supervisor over the per-window probabilities
(the decision for the window ending at sample i, compared with that window's
label) and prints one Markdown row per set: accuracy raw / baseline / current,
loading<->unloading sequences (UNKNOWN between them ignored), UNKNOWN share and
the median boundary delay (samples from a true boundary to the nearest switch into
the new phase within 1 s). `--sets tune` are the seeds the supervisor was tuned on
(100-104); `test` the held-out seeds 4242, 7, 9, plain, with the pressures 1.3x,
with the sensor noise tripled, and with only the novice driver: never tune on
those. `--speed` also times `step` (current vs baseline) on one set.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TUNE = [(seed, "clean", None) for seed in (100, 101, 102, 103, 104)]
TEST = [
    (seed, kind, driver)
    for kind, driver in (("clean", None), ("p13", None), ("noise3", None), ("clean", "novice"))
    for seed in (4242, 7, 9)
]


def load_module(path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("baseline_supervisor", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules["baseline_supervisor"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def signals_of(seed: int, kind: str, driver: str | None, cycles: int) -> tuple[Any, np.ndarray]:
    from can_gateway.core.signals import INPUT_SIGNALS
    from can_gateway.sim.sensors import SENSORS
    from can_gateway.sim.simulate import simulate

    result = simulate(cycles, seed, drivers=(driver,) if driver else None)
    x = result.signals.copy()
    if kind == "p13":  # a machine (or sensors) whose pressures read 1.3x
        for name in ("BucketCylPressureDiff", "DriveCircuitPressureDiff", "BoomCylPressureDiff"):
            x[:, INPUT_SIGNALS.index(name)] *= 1.3
    elif kind == "noise3":  # total sensor noise 3x: add sqrt(8) x the simulated sd
        rng = np.random.default_rng(seed + 99991)
        for i, name in enumerate(INPUT_SIGNALS):
            if SENSORS[name].noise_sd > 0:
                x[:, i] += rng.normal(0.0, SENSORS[name].noise_sd * np.sqrt(8.0), len(x))
    return result, x


def supervise(make: Any, probs: list[list[float]], t: np.ndarray, window: int) -> np.ndarray:
    sup = make()
    out = np.empty(len(t), dtype=np.int64)
    for i in range(len(t)):
        k = i - window + 1
        out[i] = int(sup.step(float(t[i]), probs[k] if k >= 0 else None, True).phase)
    return out[window - 1 :]


def loading_unloading_sequences(pred: np.ndarray) -> int:
    known = pred[pred != 3]
    if len(known) == 0:
        return 0
    runs = known[np.r_[0, np.flatnonzero(np.diff(known)) + 1]]
    return int(sum(1 for a, b in zip(runs[:-1], runs[1:], strict=True) if {a, b} == {1, 2}))


def boundary_delay(truth: np.ndarray, pred: np.ndarray, reach: int = 50) -> float:
    switches = np.flatnonzero(np.diff(pred)) + 1
    delays = []
    for k in (np.flatnonzero(np.diff(truth)) + 1).tolist():
        near = switches[(switches >= k - reach) & (switches <= k + reach)]
        into = [j for j in near.tolist() if pred[j] == truth[k]]
        if into:
            delays.append(min(into, key=lambda j: abs(j - k)) - k)
    return float(np.median(delays)) if delays else float("nan")


def metrics(truth: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    return {
        "acc": float(np.mean(pred == truth)),
        "lu": loading_unloading_sequences(pred),
        "unknown": float(np.mean(pred == 3)),
        "delay": boundary_delay(truth, pred),
    }


def time_steps(make: Any, probs: list[list[float]], t: list[float]) -> float:
    sup = make()
    start = time.perf_counter()
    for ti, p in zip(t, probs, strict=False):
        sup.step(ti, p, True)
    return (time.perf_counter() - start) / len(probs)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=None)
    parser.add_argument("--baseline", type=Path, default=None, help="an older supervisor.py")
    parser.add_argument("--sets", choices=("tune", "test"), default="tune")
    parser.add_argument("--cycles", type=int, default=None, help="default 20 tune, 30 test")
    parser.add_argument("--speed", action="store_true")
    args = parser.parse_args()

    from can_gateway.adapters.scorer import OnnxScorer, predict_batched
    from can_gateway.core.features import prepare, window_labels
    from can_gateway.core.supervisor import PhaseSupervisor
    from can_gateway.model import load_model_bundle
    from can_gateway.paths import default_model

    bundle = load_model_bundle(args.model if args.model else default_model())
    scorer = OnnxScorer(bundle.onnx_path, threads=1)
    spec = bundle.spec
    baseline = load_module(args.baseline).PhaseSupervisor if args.baseline else None
    cycles = args.cycles or (20 if args.sets == "tune" else 30)
    print(f"model {bundle.name}, {args.sets} sets, {cycles} cycles each")
    print(
        "| set | raw acc % | baseline % | supervised % | L<->U raw/base/sup | unknown % base/sup |"
    )
    print("|---|---|---|---|---|---|")
    print_delay = []
    timing: tuple[list[list[float]], list[float]] | None = None
    for seed, kind, driver in TUNE if args.sets == "tune" else TEST:
        result, x = signals_of(seed, kind, driver, cycles)
        windows = np.ascontiguousarray(prepare(x, spec), dtype=np.float32)
        # Rows as the pipeline hands them over: Python floats of the float32 output.
        probs = predict_batched(scorer, windows).tolist()
        truth = window_labels(result.phase_clean, spec.window, spec.lookahead)
        raw = metrics(truth, np.asarray(probs).argmax(axis=1))
        new = metrics(truth, supervise(PhaseSupervisor, probs, result.t, spec.window))
        base = (
            metrics(truth, supervise(baseline, probs, result.t, spec.window)) if baseline else None
        )
        name = f"seed {seed} {kind}" + (f" {driver}" if driver else "")
        b_acc = f"{100 * base['acc']:.2f}" if base else "-"
        b_lu = str(base["lu"]) if base else "-"
        b_unk = f"{100 * base['unknown']:.2f}" if base else "-"
        print(
            f"| {name} | {100 * raw['acc']:.2f} | {b_acc} | {100 * new['acc']:.2f} |"
            f" {raw['lu']}/{b_lu}/{new['lu']} | {b_unk}/{100 * new['unknown']:.2f} |",
            flush=True,
        )
        print_delay.append((name, raw["delay"], base["delay"] if base else None, new["delay"]))
        if timing is None:
            timing = (probs, result.t[: len(probs)].tolist())
    print("\nmedian boundary delay [samples] raw / baseline / supervised:")
    for name, r, b, n in print_delay:
        print(f"  {name}: {r:.0f} / {'-' if b is None else f'{b:.0f}'} / {n:.0f}")
    if args.speed and timing is not None:
        best_new = best_base = float("inf")
        for _ in range(6):  # interleaved, so that a busy host slows both alike
            best_new = min(best_new, time_steps(PhaseSupervisor, *timing))
            if baseline:
                best_base = min(best_base, time_steps(baseline, *timing))
        line = f"\nstep: {best_new * 1e6:.2f} us"
        if baseline:
            line += f", baseline {best_base * 1e6:.2f} us, ratio {best_new / best_base:.2f}"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
