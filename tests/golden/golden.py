"""Golden logs: small bus logs with the outputs the gateway gave on them, held byte for byte.

What belongs here: the cases (a log, a model, a settings file), how one case is
run (`can-gateway replay` with `--out` and `--tx-log`, and `evaluate --json`,
in-process, as a user types them), and the comparison that says what changed.
tests/test_golden.py runs every case with both replay paths against the
references in refs/; this file is also the command that regenerates them (in the
spirit of openpilot's process replay `--update-refs`):

    python tests/golden/golden.py                 # compare, print what changed, exit 1 if any
    python tests/golden/golden.py --update-refs   # write refs/ anew, print what changed
    python tests/golden/golden.py --make-inputs   # write inputs/ anew (only on purpose)

The inputs are committed, not simulated at test time, so a change to the
simulator never moves a reference. A reference changes only in a commit that
says why.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import io
import re
import sys
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
INPUTS = HERE / "inputs"
REFS = HERE / "refs"
ENGINES = ("batch", "stream")


@dataclass(frozen=True)
class Case:
    name: str
    log: Path
    model: str | None = None  # None: the shipped default model
    config: Path | None = None
    labels: Path | None = None  # also run `evaluate --json` against these

    def replay_args(self, engine: str, out: Path, tx: Path) -> list[str]:
        args = ["replay", str(self.log), "--engine", engine, "--out", str(out), "--tx-log", str(tx)]
        return args + self._common()

    def evaluate_args(self) -> list[str]:
        assert self.labels is not None
        return ["evaluate", "--log", str(self.log), "--labels", str(self.labels), "--json"] + (
            self._common()
        )

    def _common(self) -> list[str]:
        args: list[str] = []
        if self.model is not None:
            args += ["--model", self.model]
        if self.config is not None:
            args += ["--config", str(self.config)]
        return args


INTEGRATOR = ROOT / "examples" / "integrator"

CASES = (
    Case("clean", INPUTS / "clean.log", labels=INPUTS / "truth.csv"),
    Case("clean_crdnn_stream", INPUTS / "clean.log", model="crdnn_stream"),
    # gaps short and long, CRC flips, counter jumps, clock steps back a little and a lot,
    # error and short frames, unknown ids, a second source address, remote and 11-bit
    # frames, comments, late and repeated frames, an implausible value with a good CRC
    Case("damaged", INPUTS / "damaged.log"),
    Case("damaged_crdnn_stream", INPUTS / "damaged.log", model="crdnn_stream"),
    Case("damaged_sources", INPUTS / "damaged.log", config=INPUTS / "sources.toml"),
    Case("clean_loaded_forward", INPUTS / "clean.log", config=INPUTS / "loaded_forward.toml"),
    Case("asc", INPUTS / "clean.asc"),
    # the first 48 s of clean.log with another J1939 node on the bus: Requests for Address
    # Claimed, Software and ECU Identification, an unsupported PGN to 0x80 (NACK) and
    # globally (silence), then a lower NAME claims 0x80 (the gateway moves to 0x81)
    Case("contention", INPUTS / "contention.log"),
    Case(
        "integrator",
        INTEGRATOR / "bus.log",
        config=INTEGRATOR / "gateway.toml",
        labels=INTEGRATOR / "truth.csv",
    ),
)

# The one line of replay's summary that is a measurement, not an output.
_WALL_LINE = re.compile(r"^log [0-9.]+ s replayed in .*$", re.MULTILINE)


def _cli(args: list[str]) -> tuple[int, str, str]:
    from can_gateway.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def run_case(case: Case, engine: str, work: Path) -> dict[str, bytes]:
    """The case's outputs with one replay path: file name -> bytes."""
    work.mkdir(parents=True, exist_ok=True)
    decisions, tx = work / "decisions.jsonl", work / "tx.log"
    code, out, err = _cli(case.replay_args(engine, decisions, tx))
    summary = f"exit {code}\n{_WALL_LINE.sub('log <wall time>', out)}{err}"
    outputs = {
        "decisions.jsonl": decisions.read_bytes(),
        "tx.log": tx.read_bytes(),
        "summary.txt": summary.encode(),
    }
    if case.labels is not None:
        code, out, err = _cli(case.evaluate_args())
        outputs["evaluate.json"] = f"exit {code}\n{out}{err}".encode()
    # Paths as the checkout sees them: the same references in any clone's folder.
    root = str(ROOT) + "/"
    return {name: data.replace(root.encode(), b"") for name, data in outputs.items()}


def ref_dir(case: Case) -> Path:
    return REFS / case.name


def differences(case: Case, outputs: dict[str, bytes], limit: int = 12) -> list[str]:
    """What differs from the case's references, a few lines a file ([] when nothing)."""
    lines: list[str] = []
    for name, new in sorted(outputs.items()):
        path = ref_dir(case) / name
        old = path.read_bytes() if path.exists() else None
        if old == new:
            continue
        if old is None:
            lines.append(f"{case.name}/{name}: no reference")
            continue
        a, b = old.decode().splitlines(), new.decode().splitlines()
        changed = sum(1 for x, y in zip(a, b, strict=False) if x != y) + abs(len(a) - len(b))
        lines.append(f"{case.name}/{name}: {changed} of {len(a)} lines differ")
        diff = difflib.unified_diff(a, b, "reference", "now", n=0, lineterm="")
        lines.extend("    " + d for _, d in zip(range(limit), diff, strict=False))
    return lines


def make_inputs() -> None:
    """Write inputs/ from the simulator and the engines test's damage (on purpose only)."""
    import can

    sys.path.insert(0, str(HERE.parent))
    from test_engines import damage

    from can_gateway.adapters.logfile import read_frames
    from can_gateway.sim.buslog import write_bus_log, write_truth_csv
    from can_gateway.sim.simulate import simulate

    INPUTS.mkdir(exist_ok=True)
    result = simulate(2, 11)
    write_bus_log(result, INPUTS / "clean.log")
    write_truth_csv(result, INPUTS / "truth.csv")
    damage(INPUTS / "clean.log", INPUTS / "damaged.log", 1)
    write_contention_log(INPUTS / "clean.log", INPUTS / "contention.log")
    with can.ASCWriter(str(INPUTS / "clean.asc")) as writer:
        for t, can_id, data, ext, rem, err in read_frames(INPUTS / "clean.log"):
            writer.on_message_received(
                can.Message(
                    timestamp=t,
                    arbitration_id=can_id,
                    data=data,
                    is_extended_id=ext,
                    is_remote_frame=rem,
                    is_error_frame=err,
                    channel=0,
                )
            )


# Another node on the bus (address 0x21), what it sends into clean.log: (seconds after the
# log's first frame, identifier, data). Its NAME for the contention (not arbitrary-address
# capable, identity 7) is lower than the gateway's default NAME (arbitrary-address capable).
CONTENTION_PEER = 0x21
CONTENTION_NAME = bytes.fromhex("07000000001E0020")  # NAME 0x20001E0000000007, little-endian
CONTENTION_FRAMES = (
    (1.003, 0x18EEFF21, CONTENTION_NAME),  # its own Address Claimed for 0x21
    (2.003, 0x18EAFF21, bytes.fromhex("00EE00")),  # Request (global) for Address Claimed
    (3.003, 0x18EA8021, bytes.fromhex("DAFE00")),  # Request to 0x80: Software Identification
    (3.503, 0x18EA8021, bytes.fromhex("C5FD00")),  # Request to 0x80: ECU Identification
    (4.003, 0x18EA8021, bytes.fromhex("EEFE00")),  # Request to 0x80: PGN 65262, unsupported
    (4.503, 0x18EAFF21, bytes.fromhex("EEFE00")),  # the same, global: no answer
    (5.003, 0x18EA8021, bytes.fromhex("CAFE00")),  # Request to 0x80: DM1
    (6.003, 0x18EEFF80, CONTENTION_NAME),  # it claims 0x80 with its lower NAME
    (8.003, 0x18EAFF21, bytes.fromhex("00EE00")),  # Request (global) for Address Claimed
    (9.003, 0x18EA8021, bytes.fromhex("DAFE00")),  # to 0x80, no longer the gateway's
    (9.503, 0x18EA8121, bytes.fromhex("DAFE00")),  # to 0x81, where the gateway moved
)
CONTENTION_SECONDS = 48.0


def write_contention_log(clean: Path, out: Path) -> None:
    """clean.log's first CONTENTION_SECONDS with CONTENTION_FRAMES merged in, by time."""
    from can_gateway.adapters.logfile import CandumpWriter, read_frames

    frames = list(read_frames(clean))
    t0 = frames[0].t
    extra = [(round(t0 + dt, 6), can_id, data) for dt, can_id, data in CONTENTION_FRAMES]
    merged = [(f.t, f.can_id, f.data) for f in frames if f.t - t0 < CONTENTION_SECONDS]
    merged = sorted(merged + extra, key=lambda x: x[0])
    writer = CandumpWriter(out)
    try:
        for t, can_id, data in merged:
            writer.write(t, can_id, data)
    finally:
        writer.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--update-refs", action="store_true", help="write refs/ anew")
    parser.add_argument("--make-inputs", action="store_true", help="write inputs/ anew first")
    parser.add_argument("--case", action="append", help="only these cases (by name)")
    args = parser.parse_args(argv)
    import tempfile

    if args.make_inputs:
        make_inputs()
    changed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for case in CASES:
            if args.case and case.name not in args.case:
                continue
            runs = {e: run_case(case, e, Path(tmp) / case.name / e) for e in ENGINES}
            if runs["batch"] != runs["stream"]:
                print(f"{case.name}: the batch and the stream path differ", file=sys.stderr)
                return 2
            diff = differences(case, runs["stream"])
            changed += bool(diff)
            print("\n".join(diff) if diff else f"{case.name}: unchanged")
            if args.update_refs and diff:
                ref_dir(case).mkdir(parents=True, exist_ok=True)
                for name, data in runs["stream"].items():
                    (ref_dir(case) / name).write_bytes(data)
    print(
        f"{changed} of {len(CASES)} cases changed" + (" (refs written)" if args.update_refs else "")
    )
    return 1 if changed and not args.update_refs else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
