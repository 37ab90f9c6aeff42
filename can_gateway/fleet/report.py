"""report.html: one self-contained page over a fleet run (PNG figures embedded, no script).

What belongs here: a row per machine (hours, Y cycles per hour, cycle time mean and
p90, energy per cycle, regeneration share, fault minutes), the five figures (phase
share per machine, cycle-time distribution, energy per cycle, fault minutes per
machine, faults over time when the logs lie within two weeks) drawn with
matplotlib's Agg backend from the summary rows, the cycles and the fault bins, and
the page around them with the summary table. Opens from disk in any browser: no
server, no network, no JavaScript.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import io
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

PHASE_COLOURS = {
    "travel": "#8da0cb",
    "loading": "#fc8d62",
    "unloading": "#66c2a5",
    "unknown": "#bbbbbb",
}
TABLE_COLUMNS = [
    "machine",
    "log",
    "status",
    "start",
    "duration_s",
    "frames",
    "rejected",
    "y_cycles",
    "cycles_per_hour",
    "mean_cycle_s",
    "p90_cycle_s",
    "energy_per_cycle_kj",
    "recovered_kj",
    "accuracy",
    "warning",
]


MACHINE_COLUMNS = [
    "machine",
    "logs",
    "hours",
    "y_cycles",
    "cycles_per_hour",
    "mean_cycle_s",
    "p90_cycle_s",
    "energy_per_cycle_kj",
    "regen_share",
    "fault_minutes",
]


def fault_seconds(row: dict[str, Any]) -> dict[str, float]:
    """A summary row's seconds with each fault code (its `fault_<kind>_s` columns)."""
    return {
        key[len("fault_") : -len("_s")]: value
        for key, value in row.items()
        if key.startswith("fault_") and key.endswith("_s") and value
    }


def per_machine_rows(
    ok: Sequence[dict[str, Any]], cycles: Sequence[tuple[str, str, float, float | None, float]]
) -> list[dict[str, Any]]:
    """One row per machine over its ok logs: hours, Y cycles (core/cycles.py's, as the
    summary counts them), cycle time mean and p90 and energy per cycle over its timed
    cycles, the share of time with RegenEnable, minutes with any fault."""
    import numpy as np

    times_of = _per_machine(cycles, 3)
    energies_of = _per_machine(cycles, 4)
    out = []
    for machine in sorted({r["machine"] for r in ok}):
        rows = [r for r in ok if r["machine"] == machine]
        seconds = sum(r.get("duration_s") or 0.0 for r in rows)
        count = sum(r.get("y_cycles") or 0 for r in rows)
        times = times_of.get(machine, [])
        energies = energies_of.get(machine, [])
        regen = [r.get("regen_s") for r in rows]
        faults = sum(sum(fault_seconds(r).values()) for r in rows)
        out.append(
            {
                "machine": machine,
                "logs": len(rows),
                "hours": round(seconds / 3600.0, 3),
                "y_cycles": count,
                "cycles_per_hour": round(count * 3600.0 / seconds, 2) if seconds else None,
                "mean_cycle_s": round(float(np.mean(times)), 2) if times else None,
                "p90_cycle_s": round(float(np.quantile(times, 0.9)), 2) if times else None,
                "energy_per_cycle_kj": round(float(np.mean(energies)), 2) if energies else None,
                "regen_share": round(sum(regen) / seconds, 4)  # type: ignore[arg-type]
                if seconds and all(v is not None for v in regen)
                else None,
                "fault_minutes": round(faults / 60.0, 2),
            }
        )
    return out


def _png(fig: Any) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _stacked_bars(
    ax: Any, machines: list[str], series: dict[str, list[float]], colours: dict[str, str]
) -> None:
    """One horizontal bar per machine, the series stacked left to right."""
    left = [0.0] * len(machines)
    for label, values in series.items():
        ax.barh(machines, values, left=left, color=colours.get(label), label=label)
        left = [a + b for a, b in zip(left, values, strict=True)]


def _phase_share(rows: Sequence[dict[str, Any]]) -> str:
    import matplotlib.pyplot as plt

    seconds: dict[str, dict[str, float]] = defaultdict(lambda: dict.fromkeys(PHASE_COLOURS, 0.0))
    for r in rows:
        for phase in PHASE_COLOURS:
            seconds[r["machine"]][phase] += r.get(f"{phase}_s") or 0.0
    machines = sorted(seconds)
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.45 * max(1, len(machines))))
    share = {
        phase: [100.0 * seconds[m][phase] / (sum(seconds[m].values()) or 1.0) for m in machines]
        for phase in PHASE_COLOURS
    }
    _stacked_bars(ax, machines, share, PHASE_COLOURS)
    ax.set_xlabel("share of time [%]")
    ax.set_xlim(0, 100)
    ax.legend(ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    return _png(fig)


def _per_machine(
    cycles: Sequence[tuple[str, str, float, float | None, float]], value: int
) -> dict[str, list[float]]:
    out: dict[str, list[float]] = defaultdict(list)
    for c in cycles:
        if c[3] is not None:  # full cycles only: the stretch before the first loading is not one
            out[c[0]].append(float(c[value]))  # type: ignore[arg-type]
    return dict(sorted(out.items()))


def _distribution(per_machine: dict[str, list[float]], xlabel: str) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    if per_machine:
        ax.hist(
            list(per_machine.values()),
            bins=20,
            label=list(per_machine),
            histtype="bar",
            stacked=True,
        )
        ax.legend(frameon=False, fontsize="small")
    else:
        ax.text(0.5, 0.5, "no complete Y cycle", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("cycles")
    return _png(fig)


def _fault_minutes(rows: Sequence[dict[str, Any]]) -> str:
    """Minutes with each fault per machine (stacked bars): a scale the data always fits."""
    import matplotlib.pyplot as plt

    minutes: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for r in rows:
        for kind, value in fault_seconds(r).items():
            minutes[r["machine"]][kind] += value / 60.0
    machines = sorted({r["machine"] for r in rows})
    kinds = sorted({k for m in minutes.values() for k in m})
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.45 * max(1, len(machines))))
    if kinds:
        series = {kind: [minutes[m].get(kind, 0.0) for m in machines] for kind in kinds}
        _stacked_bars(ax, machines, series, {})
        ax.legend(ncol=3, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    else:
        ax.text(0.5, 0.5, "no faults", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("minutes with the fault")
    return _png(fig)


MAX_TIMELINE_DAYS = 14.0  # a longer span than this of fault bins is not drawn as one line


def timeline_span_days(fault_bins: Sequence[tuple[float, str, int]]) -> float:
    starts = [t for t, _, _ in fault_bins]
    return (max(starts) - min(starts)) / 86400.0 if starts else 0.0


def _faults_over_time(
    fault_bins: Sequence[tuple[float, str, int]], period_s: float, span_days: float
) -> str:
    import matplotlib.pyplot as plt

    by_kind: dict[str, dict[float, float]] = defaultdict(lambda: defaultdict(float))
    for start, kind, n in fault_bins:
        by_kind[kind][start] += n * period_s
    fig, ax = plt.subplots(figsize=(7, 3.2))
    if by_kind and span_days > MAX_TIMELINE_DAYS:
        # logs from far-apart days (or a logger whose clock starts at 1970): one time axis
        # over all of them would squeeze every fault into a few pixels
        ax.text(
            0.5,
            0.5,
            f"the logs span {span_days:.0f} days: see the fault minutes per machine",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
    elif by_kind:
        for kind, series in sorted(by_kind.items()):
            times = sorted(series)
            when: Any = [dt.datetime.fromtimestamp(t, tz=dt.UTC) for t in times]  # dates on x
            ax.plot(
                when,
                [series[t] for t in times],
                marker="o",
                markersize=3,
                linestyle="-",
                label=kind,
            )
        ax.legend(frameon=False, fontsize="small")
        fig.autofmt_xdate()
    else:
        ax.text(0.5, 0.5, "no faults", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("log time (UTC)")
    ax.set_ylabel("seconds with the fault per minute")
    return _png(fig)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e4 else f"{value:.0f}"
    if isinstance(value, dt.datetime):
        return value.strftime("%Y-%m-%d %H:%M:%S")
    return str(value)


def _table(
    key: str,
    columns: Sequence[str],
    rows: Sequence[dict[str, Any]],
    failed: Callable[[dict[str, Any]], bool] = lambda _: False,
) -> str:
    """An HTML table of `rows` under `columns`; rows for which `failed` holds are marked."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr"
        + (' class="failed"' if failed(r) else "")
        + ">"
        + "".join(f"<td>{html.escape(_cell(r.get(c)))}</td>" for c in columns)
        + "</tr>\n"
        for r in rows
    )
    return f'<table id="{key}"><thead><tr>{head}</tr></thead><tbody>\n{body}</tbody></table>'


def write_report(
    path: Path,
    summary: list[dict[str, Any]],
    cycles: Sequence[tuple[str, str, float, float | None, float]],
    fault_bins: Sequence[tuple[float, str, int]],
    *,
    period_s: float,
    title: str = "can-gateway fleet report",
) -> None:
    """The page; `summary` as summary.parquet's records (outputs.summary_table().to_pylist())."""
    import matplotlib

    matplotlib.use("Agg")
    ok = [r for r in summary if r.get("status") == "ok"]
    span = timeline_span_days(fault_bins)
    figures = [
        ("phase-share", "Phase share per machine", _phase_share(ok)),
        (
            "cycle-time",
            "Cycle-time distribution (loading to next loading)",
            _distribution(_per_machine(cycles, 3), "cycle time [s]"),
        ),
        (
            "energy-per-cycle",
            "Recovered energy per cycle",
            _distribution(_per_machine(cycles, 4), "recovered energy [kJ]"),
        ),
        ("fault-minutes", "Fault minutes per machine", _fault_minutes(ok)),
        (
            "faults",
            "Faults over time"
            + (
                f" (not drawn: the logs span {span:.0f} days; see the fault minutes per machine)"
                if span > MAX_TIMELINE_DAYS
                else ""
            ),
            _faults_over_time(fault_bins, period_s, span),
        ),
    ]
    machines = _table("machines", MACHINE_COLUMNS, per_machine_rows(ok, cycles))
    failed = len(summary) - len(ok)
    table = _table("summary", TABLE_COLUMNS, summary, failed=lambda r: r.get("status") != "ok")
    sections = "".join(
        f"<section><h2>{html.escape(caption)}</h2>"
        f'<img id="{key}" alt="{html.escape(caption)}" src="data:image/png;base64,{data}"></section>\n'
        for key, caption, data in figures
    )
    made = dt.datetime.now(tz=dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; }}
img {{ max-width: 100%; }}
table {{ border-collapse: collapse; font-size: 0.85em; }}
th, td {{ border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; }}
tr.failed td {{ background: #fde0dd; }}
</style></head>
<body>
<h1>{html.escape(title)}</h1>
<p>{len(summary)} logs, {len(ok)} ok, {failed} failed; {len({r["machine"] for r in ok})} machines.
Made {made}.</p>
<section><h2>Machines</h2>
{machines}</section>
{sections}<section><h2>Summary</h2>
{table}</section>
</body></html>
"""
    path.write_text(page, encoding="utf-8")
