"""`can-gateway plot-decisions`: a PNG of signals, truth, and the model's and supervisor's phases."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from can_gateway.cli import add_out_argument

HELP = "PNG of signals, truth where known, raw and supervised phases along time (needs matplotlib)"

PHASES = ("travel", "loading", "unloading", "unknown")
PHASE_COLOURS = {
    "travel": "#4c9f50",
    "loading": "#e0a030",
    "unloading": "#3a8fc8",
    "unknown": "#9e9e9e",
}
REGEN_COLOURS = {"regen on": "#c0392b", "regen off": "#eeeeee"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("decisions", type=Path, help="decisions JSON Lines from `replay --out`")
    add_out_argument(parser, "PNG to write")
    parser.add_argument(
        "--truth", type=Path, help="simulator truth.csv: true phases and the signals"
    )
    parser.add_argument(
        "--labels",
        type=Path,
        help="labels CSV (e.g. from `can-gateway label`): drawn as its own strip",
    )
    parser.add_argument(
        "--log", type=Path, help="bus log to take the signals from (when there is no truth.csv)"
    )
    parser.add_argument(
        "--start", type=float, help="first second to show (relative to the first decision)"
    )
    parser.add_argument("--seconds", type=float, help="how many seconds to show")


def _read_decisions(path: Path) -> list[dict[str, Any]]:
    from can_gateway.cli import CliError

    out = []
    n = 0
    try:
        with path.open(encoding="utf-8") as f:
            for n, line in enumerate(f, 1):  # noqa: B007 (n names the bad line below)
                if line.strip():
                    d = json.loads(line)
                    out.append(
                        {
                            "t": float(d["t"]),
                            "phase": d["phase"],
                            "raw_phase": d.get("raw_phase") or "unknown",
                            "regen": bool(d.get("regen")),
                            "confidence": float(d.get("confidence", 0.0)),
                        }
                    )
    except OSError as exc:
        raise CliError(f"{path}: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise CliError(f"{path}:{n}: not a decisions line: {exc}") from None
    if not out:
        raise CliError(f"{path}: no decisions")
    return out


def _signals_from_log(path: Path) -> tuple[list[float], dict[str, list[float]]]:
    from can_gateway.adapters.logfile import read_frames
    from can_gateway.codec.dbc import Codec
    from can_gateway.core.contracts import Decoded

    codec = Codec()
    ts: dict[str, list[float]] = {}
    values: dict[str, list[float]] = {}
    for f in read_frames(path):
        r = codec.decode(
            f.can_id, f.data, is_extended=f.is_extended, is_remote=f.is_remote, is_error=f.is_error
        )
        if isinstance(r, Decoded):
            for name, v in r.values.items():
                ts.setdefault(name, []).append(f.t)
                values.setdefault(name, []).append(v)
    # one time axis per signal is fine for plotting; return the speed's as the reference
    return ts.get("VehicleSpeed", []), {k: values[k] for k in values} | {
        f"_t_{k}": ts[k] for k in ts
    }


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from can_gateway.cli import CliError
    from can_gateway.core.signals import INPUT_SIGNALS, INPUT_UNITS

    decisions = _read_decisions(args.decisions)
    labels = None
    if args.labels:
        from can_gateway.analysis.labels import LabelsError, read_labels

        try:
            labels = read_labels(args.labels)
        except LabelsError as exc:
            raise CliError(str(exc)) from None
    t0 = decisions[0]["t"]
    lo = args.start if args.start is not None else 0.0
    hi = lo + args.seconds if args.seconds is not None else float("inf")
    shown = [d for d in decisions if lo <= d["t"] - t0 <= hi]
    if not shown:
        raise CliError("no decisions in the chosen time range")

    truth_t: list[float] = []
    truth_phase: list[str] = []
    signals: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if args.truth:
        import csv

        try:
            with args.truth.open(newline="") as f:
                rows = list(csv.DictReader(f))
            truth_t = [float(r["t"]) for r in rows]
            truth_phase = [r["phase"] for r in rows]
            for name in INPUT_SIGNALS:
                if rows and name in rows[0]:
                    signals[name] = (np.array(truth_t), np.array([float(r[name]) for r in rows]))
        except (OSError, KeyError, ValueError) as exc:
            raise CliError(f"{args.truth}: not a truth.csv: {exc}") from None
    elif args.log:
        _, data = _signals_from_log(args.log)
        for name in INPUT_SIGNALS:
            if name in data:
                signals[name] = (np.array(data[f"_t_{name}"]), np.array(data[name]))

    n_sig = len(signals)
    fig, axes = plt.subplots(
        n_sig + 1,
        1,
        figsize=(14, 1.6 * n_sig + 2.6),
        sharex=True,
        gridspec_kw={"height_ratios": [1.0] * n_sig + [1.4]},
    )
    axes = np.atleast_1d(axes)
    for ax, (name, (ts, vs)) in zip(axes, signals.items(), strict=False):
        mask = (ts - t0 >= lo) & (ts - t0 <= hi)
        ax.plot(ts[mask] - t0, vs[mask], lw=0.8, color="#333333")
        ax.set_ylabel(f"{name}\n[{INPUT_UNITS[name]}]", fontsize=7)
        ax.grid(alpha=0.3)

    ax = axes[-1]
    rows_drawn = []

    def strip(y: float, ts: list[float], labels: list[str], title: str) -> None:
        # one coloured bar per run of equal labels
        start = 0
        for i in range(1, len(labels) + 1):
            if i == len(labels) or labels[i] != labels[start]:
                a, b = ts[start] - t0, (ts[i - 1] - t0) + 0.02
                colour = PHASE_COLOURS.get(labels[start]) or REGEN_COLOURS.get(
                    labels[start], "#000000"
                )
                ax.broken_barh([(a, b - a)], (y, 0.8), color=colour)
                start = i
        rows_drawn.append((y + 0.4, title))

    ts_shown = [d["t"] for d in shown]
    y = 0.0
    strip(y, ts_shown, ["regen on" if d["regen"] else "regen off" for d in shown], "regen")
    y += 1
    strip(y, ts_shown, [d["phase"] for d in shown], "supervised")
    y += 1
    strip(y, ts_shown, [d["raw_phase"] for d in shown], "model (raw)")
    y += 1
    if labels is not None:
        from can_gateway.core.signals import CLASS_NAMES

        for start, end, k in zip(labels.start, labels.end, labels.phase, strict=True):
            a, b = max(start - t0, lo), min(end - t0, hi)
            if b > a:
                ax.broken_barh([(a, b - a)], (y, 0.8), color=PHASE_COLOURS[CLASS_NAMES[k]])
        rows_drawn.append((y + 0.4, "labels"))
        y += 1
    if truth_t:
        sel = [(t, p) for t, p in zip(truth_t, truth_phase, strict=True) if lo <= t - t0 <= hi]
        if sel:
            strip(y, [t for t, _ in sel], [p for _, p in sel], "truth")
            y += 1
    ax.set_yticks([r[0] for r in rows_drawn], [r[1] for r in rows_drawn], fontsize=8)
    ax.set_ylim(-0.2, y)
    ax.set_xlabel("time [s] from the first decision")
    handles = [
        matplotlib.patches.Patch(color=c, label=p)
        for p, c in (PHASE_COLOURS | REGEN_COLOURS).items()
    ]
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.35),
        fontsize=7,
        ncol=6,
        frameon=False,
    )
    fig.suptitle(f"{args.decisions.name}: {len(shown)} decisions")
    fig.tight_layout()
    try:
        fig.savefig(args.out, dpi=110)
    except OSError as exc:
        raise CliError(f"cannot write {args.out}: {exc.strerror}") from None
    plt.close(fig)
    print(f"wrote {args.out}")
    return 0
