"""What a fleet worker does with one log: replay it, summarise it, hand back tables.

What belongs here: the job every task shares (settings, model and DBC files as
bytes, sent to each worker once), their materialisation on the worker, and
`analyse_log`: one library replay of one log (`_replay`: `replay.replay_log`
with the job's engine, the array reader by default), the summary row (counters
of the pipeline, the Y cycles of its decisions (core/cycles.py) with the energy
its RegenAccount recovered in each, accuracy via
can_gateway.analysis.evaluation when a labels file was found), and the decisions as an
Arrow table. A log that cannot be
read comes back as a row whose `status` says why; nothing here raises for a
bad log. No Dask import: the function is plain, Dask ships it.
"""

from __future__ import annotations

import atexit
import hashlib
import shutil
import tempfile
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from can_gateway.config import Settings
from can_gateway.core.contracts import Decision
from can_gateway.core.cycles import PHASE_CODES, CycleCounts, track_cycles
from can_gateway.core.e2e import pgn_of
from can_gateway.core.identity import WATCHED_PGNS, IdentityCounter
from can_gateway.fleet.inputs import LogInput

if TYPE_CHECKING:
    import pyarrow as pa

    from can_gateway.core.contracts import Frame
    from can_gateway.gateway.pipeline import Pipeline
    from can_gateway.replay import ReplayStats
    from can_gateway.replay.candump_arrays import FrameArrays

STATUS_OK = "ok"
PHASES = ("travel", "loading", "unloading", "unknown")
FAULT_BIN_S = 60.0  # faults over time: decisions with a fault per minute of log
# A source address carrying less than this share of a log's extended frames is not
# taken as one of the machine's ECUs (a service tool, a stray frame).
MACHINE_ADDRESS_MIN_SHARE = 0.01


@dataclass(frozen=True)
class FleetJob:
    """What every task of a run shares; scattered to each worker once."""

    settings: Settings
    model_name: str
    model_onnx: bytes
    model_sidecar: bytes
    dbc: bytes
    reader: str = "arrays"  # replay.READERS; the decisions are the same with either

    @property
    def key(self) -> str:
        digest = hashlib.sha256(self.model_onnx + self.model_sidecar + self.dbc)
        return digest.hexdigest()[:16]


def make_job(settings: Settings, model: str | Path | None, reader: str = "arrays") -> FleetJob:
    """Read the model, its sidecar and the DBC on the client (OSError, ModelError)."""
    from can_gateway.model import load_model_bundle, sidecar_path_for
    from can_gateway.paths import default_dbc, default_model
    from can_gateway.replay import reader_name

    reader = reader_name(reader)

    bundle = load_model_bundle(
        model if model is not None else settings.model.path or default_model()
    )
    dbc = settings.gateway.dbc or default_dbc()
    return FleetJob(
        settings=settings,
        model_name=bundle.onnx_path.name,
        model_onnx=bundle.onnx_path.read_bytes(),
        model_sidecar=sidecar_path_for(bundle.onnx_path).read_bytes(),
        dbc=Path(dbc).read_bytes(),
        reader=reader,
    )


# Per worker process: the job's files written once to a private folder (key -> folder).
_MATERIALISED: dict[str, Path] = {}


def _materialise(job: FleetJob) -> tuple[Settings, Path]:
    """Settings pointing at this worker's copy of the DBC, and the model path."""
    folder = _MATERIALISED.get(job.key)
    if folder is None:
        folder = Path(tempfile.mkdtemp(prefix=f"can-gateway-fleet-{job.key}-"))
        atexit.register(shutil.rmtree, folder, True)  # gone with the worker process
        (folder / job.model_name).write_bytes(job.model_onnx)
        (folder / (job.model_name + ".json")).write_bytes(job.model_sidecar)
        (folder / "gateway.dbc").write_bytes(job.dbc)
        _MATERIALISED[job.key] = folder
    gateway = job.settings.gateway.model_copy(update={"dbc": folder / "gateway.dbc"})
    return job.settings.model_copy(update={"gateway": gateway}), folder / job.model_name


def _replay(
    pipeline: Pipeline,
    reader: str,
    path: Path,
    collect: DecisionColumns,
    notes: list[str],
    addresses: _AddressCounter | None,
) -> ReplayStats:
    """The replay of one log, as `can-gateway replay` runs it (`replay.replay_log`), with the
    source addresses counted on the way and without its scoring thread: a Dask worker has
    one thread for one core, and a replay that scored in a second thread kept 1.46 cores busy,
    so that 2 workers on 2 cores gained only 1.28x (benchmarks/fleet_scaling.py, 2026-12-18).
    The decisions are the same either way."""
    from can_gateway.replay import replay_log

    return replay_log(
        pipeline,
        path,
        reader=reader,
        on_decision=collect,
        overlap=False,
        notes=notes,
        tap=addresses,
    )


@dataclass
class DecisionColumns:
    """Decisions collected as columns (a long log's dicts would cost memory, not time)."""

    t: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    raw_phase: list[str | None] = field(default_factory=list)
    confidence: list[float] = field(default_factory=list)
    regen: list[bool] = field(default_factory=list)
    fault: list[str | None] = field(default_factory=list)
    recovered_kj: list[float] = field(default_factory=list)

    def __call__(self, d: Decision) -> None:
        self.t.append(d.t)
        self.phase.append(d.phase)
        self.raw_phase.append(d.raw_phase)
        self.confidence.append(d.confidence)
        self.regen.append(d.regen)
        self.fault.append(d.fault)
        self.recovered_kj.append(d.recovered_kj)

    def __len__(self) -> int:
        return len(self.t)

    def dicts(self) -> Iterator[dict[str, Any]]:
        for t, phase, raw, fault, regen in zip(
            self.t, self.phase, self.raw_phase, self.fault, self.regen, strict=True
        ):
            yield {"t": t, "phase": phase, "raw_phase": raw, "fault": fault, "regen": regen}

    def table(self, log: str) -> pa.Table:
        """The decisions contract's columns plus `log` (strings dictionary-encoded)."""
        import pyarrow as pa

        def strings(values: list[str | None]) -> pa.Array:
            return pa.array(values, type=pa.string()).dictionary_encode()

        return pa.table(
            {
                "t": pa.array(self.t, type=pa.float64()),
                "phase": strings(self.phase),  # type: ignore[arg-type]
                "raw_phase": strings(self.raw_phase),
                "confidence": pa.array(self.confidence, type=pa.float64()),
                "regen": pa.array(self.regen, type=pa.bool_()),
                "fault": strings(self.fault),
                "recovered_kj": pa.array(self.recovered_kj, type=pa.float64()),
                "log": pa.array([log] * len(self.t), type=pa.string()).dictionary_encode(),
            }
        )


@dataclass
class LogOutcome:
    """A task's answer: the summary row, and on success the tables for outputs and page."""

    row: dict[str, Any]
    decisions: pa.Table | None = None
    # (end t, duration s or None for the stretch before the first loading, energy kJ)
    cycles: list[tuple[float, float | None, float]] = field(default_factory=list)
    # (bin start t, fault code, decisions with it in the bin)
    fault_bins: list[tuple[float, str, int]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.row.get("status") == STATUS_OK)


def failed_row(log: LogInput, reason: str) -> dict[str, Any]:
    """The row of a log that gave no decisions: who, and why."""
    return {
        "machine": log.machine or "unknown",
        "log": log.name,
        "path": log.path,
        "status": reason,
        "warning": None,
    }


# The PGNs the identity reader is handed (core/identity.py); every other frame passes untouched.
_WATCHED = np.array(sorted(WATCHED_PGNS), dtype=np.int64)


class _AddressCounter:
    """Counts the source address (low byte) of extended data frames as they pass, and
    reads the machine's Vehicle and Component Identification on the way (core/identity.py;
    a `replay.FrameTap`)."""

    def __init__(self) -> None:
        self.counts: Counter[int] = Counter()
        self.identity = IdentityCounter()

    def frames(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        counts = self.counts
        identity = self.identity
        for frame in frames:
            if frame[3] and not frame[5]:  # is_extended and not is_error
                counts[frame[1] & 0xFF] += 1
                if pgn_of(frame[1]) in WATCHED_PGNS:
                    identity.on_frame(frame[1], frame[2])
            yield frame

    def chunks(self, chunks: Iterable[FrameArrays]) -> Iterator[FrameArrays]:
        """The same over the array reader's chunks: one array operation a chunk, and the
        few transport and identity frames one by one."""
        counts = self.counts
        for arrays in chunks:
            mask = arrays.is_extended & ~arrays.is_error
            found, n = np.unique(arrays.can_id[mask] & 0xFF, return_counts=True)
            counts.update(dict(zip(found.tolist(), n.tolist(), strict=True)))
            for i in np.flatnonzero(mask & np.isin(arrays.pgn(), _WATCHED)).tolist():
                self.identity.on_frame(int(arrays.can_id[i]), arrays.payload(i))
            yield arrays

    def machine(self, own_address: int) -> str:
        """`sa-03-21`: the addresses that sent at least MACHINE_ADDRESS_MIN_SHARE of frames."""
        counts = {a: n for a, n in self.counts.items() if a != own_address}
        total = sum(counts.values())
        if not total:
            return "unknown"
        kept = sorted(a for a, n in counts.items() if n >= MACHINE_ADDRESS_MIN_SHARE * total)
        return "sa-" + "-".join(f"{a:02x}" for a in kept)


def analyse_log(log: LogInput, job: FleetJob) -> LogOutcome:
    """Replay one log and summarise it; a bad log is a row with its reason, never a raise."""
    import time

    from can_gateway.adapters.logfile import LogFormatError
    from can_gateway.gateway.runtime import StartupError
    from can_gateway.replay import pipeline_for

    wall0, cpu0 = time.monotonic(), time.process_time()
    try:
        settings, model_path = _materialise(job)
        pipeline = pipeline_for(settings, model_path, job.reader)
    except (StartupError, OSError) as exc:
        return LogOutcome(failed_row(log, f"model: {exc}"))
    notes: list[str] = []
    collect = DecisionColumns()
    addresses = _AddressCounter() if log.machine is None else None
    try:
        stats = _replay(pipeline, job.reader, Path(log.path), collect, notes, addresses)
    except LogFormatError as exc:
        return LogOutcome(failed_row(log, str(exc)))
    except OSError as exc:
        return LogOutcome(failed_row(log, f"{log.path}: cannot read the log: {exc}"))
    if not len(collect):
        return LogOutcome(failed_row(log, f"{log.path}: no decisions (the log holds no frames)"))
    machine = log.machine
    if machine is None and addresses is not None:
        machine, identity_note = addresses.identity.name()
        notes += [identity_note] if identity_note else []
        if machine is None:
            machine = addresses.machine(settings.gateway.source_address)
            notes.append(
                f"machine named {machine} by its source addresses: the log has no Vehicle or"
                " Component Identification and no --machine-from was given, so machines of"
                " one model share this name"
            )
    machine = machine or "unknown"
    accuracy, label_note = _accuracy(log, collect, stats)
    notes += [label_note] if label_note else []
    cycles = track_log_cycles(collect)
    row = summary_row(
        log, machine, job.model_name, pipeline, stats, accuracy, notes, cycles, sum(collect.regen)
    )
    row["wall_s"] = round(time.monotonic() - wall0, 3)
    row["cpu_s"] = round(time.process_time() - cpu0, 3)  # the worker process's, scorer thread too
    return LogOutcome(
        row,
        decisions=collect.table(log.name),
        cycles=_cycles(cycles),
        fault_bins=_fault_bins(collect),
    )


def _accuracy(
    log: LogInput, collect: DecisionColumns, stats: ReplayStats
) -> tuple[float | None, str | None]:
    """Supervised accuracy against the labels file (evaluation.score), or why there is none."""
    if log.labels is None:
        return None, None
    from can_gateway.analysis.evaluation import Decisions, score
    from can_gateway.analysis.labels import LabelsError, read_labels

    try:
        labels = read_labels(log.labels)
        labels.check_within(
            stats.first_t or collect.t[0], stats.last_t or collect.t[-1], Path(log.path).name
        )
    except LabelsError as exc:
        return None, f"labels not used: {exc}"
    value = score(Decisions.of(collect.dicts()), labels)["accuracy"]
    return (None if value is None else float(value)), None


def summary_row(
    log: LogInput,
    machine: str,
    model: str,
    pipeline: Pipeline,
    stats: ReplayStats,
    accuracy: float | None,
    notes: list[str],
    cycles: CycleCounts,
    regen_decisions: int,
) -> dict[str, Any]:
    """The summary columns of one log (names in outputs.SUMMARY_COLUMNS, then per reason/kind)."""
    c = pipeline.counters
    period = pipeline.period
    account = pipeline.regen_account
    duration = stats.log_s
    timed = [cy for cy in cycles.cycles if cy.cycle_s is not None]
    times = [cy.cycle_s for cy in timed if cy.cycle_s is not None]
    energies = [cy.energy_kj for cy in timed if cy.energy_kj is not None]
    row: dict[str, Any] = {
        "machine": machine,
        "log": log.name,
        "path": log.path,
        "start_t": stats.first_t,
        "end_t": stats.last_t,
        "duration_s": round(duration, 3),
        "frames": c.frames_in,
        "frames_accepted": c.frames_accepted,
        "rejected": sum(c.rejected.values()),
        "error_frames": c.error_frames,
        "decisions": stats.decisions,
        **{f"{p}_s": round(c.phase_ticks.get(p, 0) * period, 3) for p in PHASES},
        "regen_s": round(regen_decisions * period, 3),
        # Y cycles as core/cycles.py counts them: a loading (re-digs merged) and an unloading
        "y_cycles": len(cycles.cycles),
        "cycles_per_hour": (
            round(len(cycles.cycles) * 3600.0 / duration, 2) if duration > 0 else None
        ),
        "mean_cycle_s": round(float(np.mean(times)), 3) if times else None,
        "p90_cycle_s": round(float(np.quantile(times, 0.9)), 3) if times else None,
        "energy_per_cycle_kj": round(float(np.mean(energies)), 3) if energies else None,
        "recovered_kj": round(account.total_energy_j / 1e3, 3),
        "model": model,
        "accuracy": None if accuracy is None else round(accuracy, 6),
        "status": STATUS_OK,
        "warning": "; ".join(notes) if notes else None,
    }
    for reason, n in c.rejected.items():
        row[f"rejected_{reason}"] = n
    for kind, n in c.fault_ticks.items():
        row[f"fault_{kind}_s"] = round(n * period, 3)
    return row


def track_log_cycles(collect: DecisionColumns) -> CycleCounts:
    """The Y cycles of a log's decisions (core/cycles.py), with the energy each recovered.

    A decision's `recovered_kj` is the regen account's energy since the last entry into
    loading (it starts again at each), so the energy so far is rebuilt from its rises.
    """
    energy: list[float] = []
    total = previous = 0.0
    for kj in collect.recovered_kj:
        total += kj - previous if kj >= previous else kj
        previous = kj
        energy.append(total)
    codes = [PHASE_CODES.get(p, PHASE_CODES["unknown"]) for p in collect.phase]
    return track_cycles(collect.t, codes, energy)


def _cycles(cycles: CycleCounts) -> list[tuple[float, float | None, float]]:
    """(end t, or the unloading's start for the last cycle; duration s; energy kJ) a cycle."""
    return [
        (
            c.end_t if c.end_t is not None else c.unloading_start_t,
            None if c.cycle_s is None else round(c.cycle_s, 3),
            round(c.energy_kj or 0.0, 3),
        )
        for c in cycles.cycles
    ]


def _fault_bins(collect: DecisionColumns) -> list[tuple[float, str, int]]:
    t = np.asarray(collect.t, dtype=np.float64)
    faults = np.asarray([f or "" for f in collect.fault], dtype=object)
    has = faults != ""
    if not has.any():
        return []
    bins = np.floor(t[has] / FAULT_BIN_S) * FAULT_BIN_S
    counts = Counter(zip(bins.tolist(), faults[has].tolist(), strict=True))
    return [(b, str(kind), n) for (b, kind), n in sorted(counts.items())]
