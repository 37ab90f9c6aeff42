"""The files `fleet` writes in DIR (besides report.html).

What belongs here: the layout and the column order of the outputs.

- `decisions/machine=<m>/<log>.parquet`: hive-partitioned by machine (the
  machine is the partition, not a column in the file; `pyarrow.dataset` and
  Dask read it back as one); one row per decision: t, phase, raw_phase,
  confidence, regen, fault, recovered_kj (as `replay --out`), and `log`.
- `summary.parquet` and `summary.csv`: a row per log, in the order of LOGS.
- `cycles.parquet`: a row per Y cycle the gateway counted (machine, log, end
  time, duration, recovered energy), what the page's distributions are drawn from.
"""

from __future__ import annotations

import csv
import datetime as dt
import re
import shutil
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pyarrow as pa
import pyarrow.parquet as pq

DECISIONS_DIR = "decisions"

# Fixed summary columns, in order; `rejected_<reason>` follow `rejected` and
# `fault_<kind>_s` follow `recovered_kj`, for every reason and kind seen in the run.
LEADING = ["machine", "log", "status", "start", "end", "duration_s", "frames", "frames_accepted"]
MIDDLE = [
    "error_frames",
    "decisions",
    "travel_s",
    "loading_s",
    "unloading_s",
    "unknown_s",
    "regen_s",
    "y_cycles",
    "cycles_per_hour",
    "mean_cycle_s",
    "p90_cycle_s",
    "energy_per_cycle_kj",
    "recovered_kj",
]
TRAILING = ["model", "accuracy", "warning", "wall_s", "cpu_s", "path"]
INTEGER_COLUMNS = {"frames", "frames_accepted", "rejected", "error_frames", "decisions", "y_cycles"}
STRING_COLUMNS = {"machine", "log", "status", "model", "warning", "path"}
TIME_COLUMNS = {"start": "start_t", "end": "end_t"}


def prepare(out_dir: Path) -> None:
    """Create DIR; a previous run's decisions/ goes (its files would mix with this run's)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    decisions = out_dir / DECISIONS_DIR
    if decisions.exists():
        shutil.rmtree(decisions)
    decisions.mkdir()


def _file_name(log: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", log) + ".parquet"


def write_decisions(out_dir: Path, machine: str, log: str, table: pa.Table) -> Path:
    """One log's decisions into its machine's partition (machine URI-encoded, as hive reads it)."""
    folder = out_dir / DECISIONS_DIR / f"machine={quote(machine, safe='')}"
    folder.mkdir(exist_ok=True)
    path = folder / _file_name(log)
    pq.write_table(table, path)
    return path


def summary_columns(rows: list[dict[str, Any]]) -> list[str]:
    rejected = sorted({k for r in rows for k in r if k.startswith("rejected_")})
    faults = sorted({k for r in rows for k in r if k.startswith("fault_")})
    return [*LEADING, "rejected", *rejected, *MIDDLE, *faults, *TRAILING]


def _utc(t: float | None) -> dt.datetime | None:
    return None if t is None else dt.datetime.fromtimestamp(t, tz=dt.UTC)


def summary_table(rows: list[dict[str, Any]]) -> pa.Table:
    """Rows as a typed table: counts 0 where an ok log never saw a reason or kind."""
    columns = summary_columns(rows)
    data: dict[str, pa.Array] = {}
    for name in columns:
        if name in TIME_COLUMNS:
            values: list[Any] = [_utc(r.get(TIME_COLUMNS[name])) for r in rows]
            data[name] = pa.array(values, type=pa.timestamp("ms", tz="UTC"))
            continue
        counted = name.startswith(("rejected_", "fault_"))
        values = [r.get(name, 0 if counted and r.get("status") == "ok" else None) for r in rows]
        if name in STRING_COLUMNS:
            kind = pa.string()
        elif name in INTEGER_COLUMNS or name.startswith("rejected_"):
            kind = pa.int64()
        else:
            kind = pa.float64()
        data[name] = pa.array(values, type=kind)
    return pa.table(data)


def write_summary(out_dir: Path, rows: list[dict[str, Any]]) -> pa.Table:
    """summary.parquet and summary.csv (ISO 8601 UTC times, empty cells for none)."""
    table = summary_table(rows)
    pq.write_table(table, out_dir / "summary.parquet")
    with (out_dir / "summary.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(table.column_names)
        for record in table.to_pylist():
            writer.writerow([_cell(v) for v in record.values()])
    return table


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, dt.datetime):
        return value.isoformat(timespec="milliseconds").replace("+00:00", "Z")
    return str(value)


def write_cycles(out_dir: Path, rows: list[tuple[str, str, float, float | None, float]]) -> None:
    """cycles.parquet: (machine, log, end_t, duration_s, energy_kj) per counted cycle."""
    machine, log, end_t, duration, energy = (
        (list(c) for c in zip(*rows, strict=True)) if rows else ([], [], [], [], [])
    )
    pq.write_table(
        pa.table(
            {
                "machine": pa.array(machine, type=pa.string()),
                "log": pa.array(log, type=pa.string()),
                "end_t": pa.array(end_t, type=pa.float64()),
                "duration_s": pa.array(duration, type=pa.float64()),
                "energy_kj": pa.array(energy, type=pa.float64()),
            }
        ),
        out_dir / "cycles.parquet",
    )
