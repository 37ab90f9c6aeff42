"""Files of a simulation: the candump `-L` bus log and the truth CSV.

Bus log: for every sample k both machine messages (WL_Hydraulics, WL_Drive)
are stamped inside [t_k, t_k + 20 ms), the hydraulics ECU about 1 ms and the
drive ECU about 6 ms after the sample instant, each with 0.3 ms gaussian
jitter, so the stamps are strictly increasing. Values are clipped to the DBC
ranges and encoded through the Codec with counter and CRC; each message has
its own counter 0..15 that wraps. The jitter comes from a Generator seeded
with `seed`: same result and seed, same bytes. Frames a result marks as
missing (`SimulationResult.missing_frames`, sensor dropouts of a domain) are not
written at all.
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, SIGNAL_MESSAGE, Phase

if TYPE_CHECKING:
    from can_gateway.adapters.codec import Codec
    from can_gateway.sim.simulate import SimulationResult

HYDRAULICS = "WL_Hydraulics"
DRIVE = "WL_Drive"
# Offset of each ECU's frame after the sample instant and its jitter [s].
FRAME_OFFSET_S = {HYDRAULICS: 0.001, DRIVE: 0.006}
JITTER_SD_S = 0.0003
_INTEGER_SIGNALS = {"DirectionSelector"}


def _message_values(
    codec: Codec, signals: npt.NDArray[np.float64]
) -> dict[str, list[dict[str, float]]]:
    """Per message, per sample: the signal values clipped to the DBC ranges."""
    out: dict[str, list[dict[str, float]]] = {}
    for message_name in (HYDRAULICS, DRIVE):
        message = codec.message(message_name)
        names = [n for n in INPUT_SIGNALS if SIGNAL_MESSAGE[n] == message_name]
        columns = []
        for name in names:
            sig = message.get_signal_by_name(name)
            col = np.clip(signals[:, INPUT_SIGNALS.index(name)], sig.minimum, sig.maximum)
            columns.append([int(v) for v in col] if name in _INTEGER_SIGNALS else col.tolist())
        out[message_name] = [
            dict(zip(names, row, strict=True)) for row in zip(*columns, strict=True)
        ]
    return out


def frames(
    result: SimulationResult,
    *,
    seed: int = 0,
    codec: Codec | None = None,
    counters: dict[str, int] | None = None,
) -> Iterator[tuple[float, int, bytes]]:
    """(timestamp, can_id, 8 data bytes) of every machine frame, in time order."""
    from can_gateway.adapters.codec import Codec

    codec = codec or Codec()
    rng = np.random.default_rng(seed)
    n = len(result.t)
    stamps = {}
    for name, offset in FRAME_OFFSET_S.items():
        jitter = np.clip(rng.normal(0.0, JITTER_SD_S, n), -0.0009, 0.0009)
        stamps[name] = result.t + offset + jitter
    values = _message_values(codec, result.signals)
    ids = {name: codec.frame_id(name) for name in FRAME_OFFSET_S}
    # the caller's dict (a player's running counters) is advanced in place
    counter = counters if counters is not None else dict.fromkeys(FRAME_OFFSET_S, 0)
    # frames a message never sent (simulate_domain's dropouts): no line, and the ECU's
    # counter does not advance, so the receiver sees a gap and a timeout, not a bad counter
    missing = {name: result.missing_frames.get(name) for name in (HYDRAULICS, DRIVE)}
    for k in range(n):
        for name in (HYDRAULICS, DRIVE):
            gap = missing[name]
            if gap is not None and gap[k]:
                continue
            data = codec.encode(name, values[name][k], counter[name])
            counter[name] = (counter[name] + 1) % 16
            yield float(stamps[name][k]), ids[name], data


def write_bus_log(
    result: SimulationResult, path: str | Path, *, channel: str = "can0", seed: int = 0
) -> int:
    """Write the candump `-L` log of `result`; returns the number of frames written."""
    count = 0
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        lines = []
        for stamp, can_id, data in frames(result, seed=seed):
            lines.append(f"({stamp:.6f}) {channel} {can_id:08X}#{data.hex().upper()}\n")
            count += 1
            if len(lines) >= 4096:
                fh.writelines(lines)
                lines.clear()
        fh.writelines(lines)
    return count


def _decimals(scale: float) -> int:
    return max(0, int(round(-np.log10(scale)))) if scale < 1 else 0


def write_truth_csv(result: SimulationResult, path: str | Path, *, extra: bool = False) -> None:
    """Columns t, phase (travel/loading/unloading), then the five INPUT_SIGNALS in DBC units.

    `phase` is `result.phase`, i.e. after any label noise the run was asked for; the
    signals are exactly the values the bus log carries. `extra` appends the columns
    `cycle` (index) and `variant` (its cycle variant) after them.
    """
    from can_gateway.sim.sensors import dbc_limits

    limits = dbc_limits()
    formats = [f"{{:.{_decimals(limits[name].scale)}f}}" for name in INPUT_SIGNALS]
    labels = [Phase(p).label for p in range(3)]
    with open(path, "w", encoding="ascii", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(["t", "phase", *INPUT_SIGNALS, *(["cycle", "variant"] if extra else [])])
        variants = [c.variant for c in result.cycles_info]
        cycles = result.cycle.tolist()
        for k, (t, phase, row) in enumerate(
            zip(result.t.tolist(), result.phase.tolist(), result.signals.tolist(), strict=True)
        ):
            line = [
                f"{t:.6f}",
                labels[phase],
                *(f.format(v) for f, v in zip(formats, row, strict=True)),
            ]
            if extra:
                line += [str(cycles[k]), variants[cycles[k]]]
            writer.writerow(line)


def read_truth_csv(
    path: str | Path,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int8], npt.NDArray[np.float64]]:
    """(t, phase as int8, signals (N, 5) in INPUT_SIGNALS order); ValueError with the line on bad input."""
    path = Path(path)
    with open(path, encoding="ascii", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        expected = ["t", "phase", *INPUT_SIGNALS]
        if header is None or [h.strip() for h in header[: len(expected)]] != expected:
            raise ValueError(f"{path}: header must start with {','.join(expected)}")
        t, phase, signals = [], [], []
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                t.append(float(row[0]))
                phase.append(int(Phase.from_label(row[1])))
                signals.append([float(v) for v in row[2 : 2 + len(INPUT_SIGNALS)]])
                if len(signals[-1]) != len(INPUT_SIGNALS):
                    raise ValueError("too few columns")
            except (ValueError, IndexError) as exc:
                raise ValueError(f"{path}:{line_no}: {exc}") from None
    return (
        np.asarray(t, dtype=np.float64),
        np.asarray(phase, dtype=np.int8),
        np.asarray(signals, dtype=np.float64).reshape(-1, len(INPUT_SIGNALS)),
    )


__all__ = ["SAMPLE_PERIOD_S", "frames", "read_truth_csv", "write_bus_log", "write_truth_csv"]
