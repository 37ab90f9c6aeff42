"""Makes the vcan tests' inputs on the host, where it takes a second; in the
emulated VM it would take minutes. `tests/vcan/run` calls it before booting:

    python tests/vcan/prepare.py DIR

DIR then holds a simulated bus log (one Y cycle), the model the live gateway
runs, the decisions and commands of `can-gateway replay` over that log, and
the tiny test model. The tests read DIR from $VCAN_DATA and call
prepare() themselves when it is not set.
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

    @classmethod
    def load(cls, directory: Path) -> Scenario:
        meta = json.loads((directory / "scenario.json").read_text())
        return cls(directory=directory, **{k: directory / v for k, v in meta.items()})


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
    meta = {
        "bus_log": "sim/bus.log",
        "model": model.name,
        "settings": "vcan.toml",
        "tiny_model": tiny.name,
        "replay_decisions": "replay.jsonl",
        "replay_commands": "replay_tx.log",
    }
    (directory / "scenario.json").write_text(json.dumps(meta, indent=1))
    return Scenario.load(directory)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: prepare.py DIR")
    scenario = prepare(Path(sys.argv[1]).resolve())
    print(f"prepared {scenario.directory}: model {scenario.model.name}")
