"""Makes the vcan tests' inputs on the host, where it takes a second; in the
emulated VM it would take minutes. `tests/vcan/run` calls it before booting:

    python tests/vcan/prepare.py DIR

DIR then holds a simulated bus log (one Y cycle), the model the live gateway
runs, the decisions and commands of `can-gateway replay` over that log, and
the tiny test model; for the J1939 tests the tiny model with an input envelope
(fitted on the simulated log) and a log that leaves that envelope. The tests read
DIR from $VCAN_DATA and call prepare() themselves when it is not set.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
ROOT = TESTS.parent
# The emulated VM cannot hold a 20 ms cadence (canplayer's frames come in
# bursts with gaps of 100-300 ms when the host is busy), so both the live
# gateway and the replay it is compared with tolerate half a second of
# silence before they call an input timed out. Same settings on both sides.
SETTINGS_TOML = """\
[gateway]
input_timeout_s = 0.5
"""
# One short Y cycle (about 29 s) with all three phases.
SIMULATION = ["--cycles", "1", "--seed", "3", "--distance", "6", "--driver", "experienced"]


@dataclass(frozen=True)
class Scenario:
    directory: Path
    bus_log: Path  # candump -L, channel can0
    model: Path  # what `run` and `replay` use (the tiny model, see prepare())
    settings: Path  # the TOML both use
    tiny_model: Path
    replay_decisions: Path  # JSON Lines
    replay_commands: Path  # candump -L, log clock
    envelope_model: Path  # the tiny model with an input envelope (out-of-distribution guard)
    ood_log: Path  # candump -L: OOD_NORMAL_S inside the envelope, then OOD_FOREIGN_S outside

    @classmethod
    def load(cls, directory: Path) -> Scenario:
        meta = json.loads((directory / "scenario.json").read_text())
        return cls(directory=directory, **{k: directory / v for k, v in meta.items()})


OOD_NORMAL_S = 4.0
OOD_FOREIGN_S = 6.0


def _cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "can_gateway", *args], check=True, cwd=ROOT)


def prepare(directory: Path) -> Scenario:
    sys.path.insert(0, str(TESTS))
    from gateway_fixtures import make_tiny_model

    directory.mkdir(parents=True, exist_ok=True)
    tiny = make_tiny_model(directory, name="tiny")
    # Not the shipped CRDNN: under emulation (TCG, SIMD emulated) it replays at
    # 0.4x real time, so a live gateway in the VM could not keep up with 50 Hz.
    # The tiny linear model is a real ONNX graph run by onnxruntime at >10x.
    model = tiny
    (directory / "vcan.toml").write_text(SETTINGS_TOML)
    _cli("simulate", "--out", str(directory / "sim"), *SIMULATION)
    _cli(
        "replay",
        str(directory / "sim" / "bus.log"),
        "--model",
        str(model),
        "--config",
        str(directory / "vcan.toml"),
        "--out",
        str(directory / "replay.jsonl"),
        "--tx-log",
        str(directory / "replay_tx.log"),
        "--quiet",
    )
    _envelope_inputs(directory, tiny)
    meta = {
        "envelope_model": "tiny_envelope.onnx",
        "ood_log": "ood.log",
        "bus_log": "sim/bus.log",
        "model": model.name,
        "settings": "vcan.toml",
        "tiny_model": tiny.name,
        "replay_decisions": "replay.jsonl",
        "replay_commands": "replay_tx.log",
    }
    (directory / "scenario.json").write_text(json.dumps(meta, indent=1))
    return Scenario.load(directory)


def _envelope_inputs(directory: Path, tiny: Path) -> None:
    """The tiny model again, its sidecar with an input envelope fitted on the simulated
    log's signals; and a log of those signals, then the same with the pressures tripled
    (plausible values the model never saw: out of distribution)."""
    import shutil

    import numpy as np
    from gateway_fixtures import frames_from_signals

    from can_gateway.codec.dbc import Codec
    from can_gateway.core.ood import PRESSURE_SIGNALS, fit_envelope
    from can_gateway.core.signals import INPUT_SIGNALS

    truth = np.genfromtxt(directory / "sim" / "truth.csv", delimiter=",", names=True)
    signals = np.column_stack([truth[name] for name in INPUT_SIGNALS]).astype(float)
    model = directory / "tiny_envelope.onnx"
    shutil.copyfile(tiny, model)
    sidecar = json.loads(tiny.with_name(tiny.name + ".json").read_text())
    sidecar["input_envelope"] = fit_envelope(signals, source="tests/vcan simulated log")
    model.with_name(model.name + ".json").write_text(json.dumps(sidecar))
    n_normal, n_foreign = int(OOD_NORMAL_S / 0.02), int(OOD_FOREIGN_S / 0.02)
    foreign = signals[n_normal : n_normal + n_foreign].copy()
    pressures = [INPUT_SIGNALS.index(n) for n in PRESSURE_SIGNALS]
    foreign[:, pressures] *= 3.0
    limits = np.array([400.0, 50.0, 3.0, 500.0, 400.0])  # inside the DBC's ranges
    foreign = np.clip(foreign, -limits, limits)
    frames = frames_from_signals(Codec(), np.vstack([signals[:n_normal], foreign]), 100.0)
    (directory / "ood.log").write_text(
        "".join(f"({f.t:.6f}) can0 {f.can_id:08X}#{f.data.hex().upper()}\n" for f in frames)
    )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: prepare.py DIR")
    scenario = prepare(Path(sys.argv[1]).resolve())
    print(f"prepared {scenario.directory}: model {scenario.model.name}")
