"""Fuzz the receive path: random and mutated frames through decode, validation and supervisor.

Not part of the unit suite; run it by hand or in a nightly job:

    nice -n 10 .venv/bin/python tools/fuzz.py --frames 1000000 --seed 1

Each frame goes through the cantools `Codec.decode`, the precompiled
`FastCodec.decode` the pipeline uses (when present; both must give the same
answer), `InputMonitor.on_frame`; every second frame the monitor is sampled and
`PhaseSupervisor.step` runs on the sample's validity with model outputs that
are sometimes garbage. The frame mix: well-formed frames from a random walk of
plausible values, bit flips, wrong counters with a correct CRC, random payloads
with a correct CRC, wrong lengths (0..64 bytes), replays of old frames, other
identifiers and source addresses, remote/error/standard frames, fully random
frames (in 30 % of 500-frame stretches only well-formed ones, so recovery is
exercised too); the clock sometimes jumps back, far forward, pauses, or is NaN.

With `--pipeline` every frame also goes to a whole Pipeline through the replay
TickDriver (the test suite's tiny ONNX model, TSC1 on), and on every tick:

- nothing escapes it; every tick sends GW_PhaseCommand with a good CRC and a
  counter one more than the previous command's (mod 16), and a TSC1 with a good
  J1939-71 checksum and a counter one more than the previous TSC1's (mod 8),
  exactly while the gateway's J1939 claim stands as its own frames tell: from the
  address of its latest Address Claimed, 250 ms or more after the one that opened
  that claim (a new address), never after a Cannot Claim; the held ticks are
  counted; commands from another than the preferred address never regenerate;
- no RegenEnable 1 and no active TSC1 override (mode != 0) while the phase is
  unknown, the decision has an input fault (timeout, invalid, starting) or the
  inputs are out of distribution, and no known phase with an input fault;
- independently of the pipeline's own verdict: RegenEnable 1 or an override only
  when both machine messages had a frame accepted by this tool's own
  InputMonitor (fed the same frames) no longer than the timeout before the
  tick's sample (the decided sample plus the supervisor's lag): no regeneration
  from stale inputs;
- the override is on only together with RegenEnable 1;
- at the end, the pipeline counted every frame it was given (frames_in), and
  frames accepted + rejected + handed to the J1939 node add up to it.

With `--compare-logs K` every K-th stretch of `--log-frames` frames (default
20,000) is also written as a candump log and replayed with both engines
(batch and stream, fresh pipelines): decisions and every frame sent must be
equal (batch == stream on the fuzzed logs).

Checked for every frame and sample: nothing raises; decode returns Decoded or
Rejected; the two decoders agree; a sample is valid exactly when it has values,
and then they are finite; the supervisor says UNKNOWN whenever inputs are
invalid and never switches loading <-> unloading; at the end the monitor's
verdict counters add up to the frames fed. Exit status 1 on any crash or
broken invariant, with the first few reproducers (seed, frame index).
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from can_gateway.codec.dbc import Codec  # noqa: E402
from can_gateway.core import e2e  # noqa: E402
from can_gateway.core.contracts import (  # noqa: E402
    Decoded,
    Frame,  # noqa: E402
    Rejected,
)
from can_gateway.core.monitor import InputMonitor  # noqa: E402
from can_gateway.core.plausibility import default_message_specs  # noqa: E402
from can_gateway.core.signals import SAMPLE_PERIOD_S, Phase  # noqa: E402
from can_gateway.core.supervisor import PhaseSupervisor  # noqa: E402

MACHINE = ("WL_Hydraulics", "WL_Drive")
# Relative weights of the frame kinds.
KINDS = {
    "good": 40,
    "bitflip": 12,
    "bad_counter": 7,
    "random_payload_good_crc": 7,
    "length": 6,
    "replay": 8,
    "other_id": 6,
    "flags": 5,
    "random": 9,
    # J1939 network management (--j1939 W gives it weight W; 0 by default): Address Claimed
    # from other nodes (our address among theirs, NAMEs above and below ours), Cannot
    # Claim, Requests to us and to all, transport / acknowledgment frames with any payload.
    # A lost address stays lost (FaultCode 8, no RegenEnable) until a restart, so the runs
    # that check regeneration leave it out.
    "j1939": 0,
}
OUR_ADDRESS = 0x80  # the settings' preferred address ([j1939] address)
MAX_REPORTS = 5
INPUT_FAULTS = {"input_timeout", "input_invalid", "starting"}
# no RegenEnable and no override with these (the phase is unknown with the first three)
NO_REGEN_FAULTS = INPUT_FAULTS | {"out_of_distribution"}
STRETCH = 500  # frames
CLEAN_SHARE = 0.3  # of the stretches carry only well-formed frames


def _load_fast_codec(codec: Codec) -> Any | None:
    try:
        from can_gateway.codec.fast import FastCodec
    except ImportError:
        return None
    return FastCodec(codec)


class Machine:
    """Plausible values as a slow random walk, so well-formed traffic does become valid."""

    def __init__(self, rng: random.Random, codec: Codec, encode: Callable[..., bytes]) -> None:
        self.rng = rng
        self.encode = encode
        self.values = {
            "WL_Hydraulics": {"BucketCylPressureDiff": 20.0, "BoomCylPressureDiff": 60.0},
            "WL_Drive": {
                "VehicleSpeed": 5.0,
                "DriveCircuitPressureDiff": 100.0,
                "DirectionSelector": 1,
            },
        }
        self.steps = {"BucketCylPressureDiff": 5.0, "BoomCylPressureDiff": 5.0, "VehicleSpeed": 0.2}
        self.steps["DriveCircuitPressureDiff"] = 8.0
        self.limits = {"BucketCylPressureDiff": 390.0, "BoomCylPressureDiff": 390.0}
        self.limits |= {"VehicleSpeed": 45.0, "DriveCircuitPressureDiff": 490.0}
        self.counters = dict.fromkeys(MACHINE, 0)
        self.ids = {name: codec.frame_id(name) for name in MACHINE}
        self.pgns = {name: codec.pgn(name) for name in MACHINE}

    def frame(self, name: str) -> tuple[int, bytes]:
        values = self.values[name]
        for signal in values:
            if signal == "DirectionSelector":
                if self.rng.random() < 0.01:
                    values[signal] = self.rng.choice((0, 1, 2))
                continue
            limit = self.limits[signal]
            step = self.steps[signal]
            values[signal] = round(
                min(limit, max(-limit, values[signal] + self.rng.uniform(-step, step))), 2
            )
        counter = self.counters[name]
        self.counters[name] = e2e.next_counter(counter)
        return self.ids[name], self.encode(name, values, counter)


class Fuzzer:
    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)
        self.codec = Codec()
        self.fast = _load_fast_codec(self.codec)
        # Encoding is not under test here; the fast encoder only makes the run quicker.
        encode = self.fast.encode if self.fast is not None else self.codec.encode
        self.machine = Machine(self.rng, self.codec, encode)
        self.monitor = InputMonitor(default_message_specs())
        self.supervisor = PhaseSupervisor()
        self.history: list[tuple[int, bytes]] = []
        self.kinds = list(KINDS)
        self.weights = list(KINDS.values())
        self.t = 1_700_000_000.0
        self.kind_counts: Counter[str] = Counter()
        self.crashes = 0
        self.violations = 0
        self.mismatches = 0
        self.reports: list[str] = []
        self.samples = 0
        self.valid_samples = 0
        self.previous_phase = Phase.UNKNOWN
        self.model_phase = 0
        self.clean = False
        self.driver: Any | None = None
        self.pipeline_crashes = 0
        self.engine_id: int | None = None
        self.ticks = 0
        self.pipeline_frames = 0
        self.engine_commands = 0
        self.held_ticks = 0  # ticks without commands: the J1939 claim did not stand
        # the J1939 claim as the gateway's own frames tell it (see _claim_stands)
        self.claim_source: int | None = None
        self.claim_opened = 0.0
        self.claim_last_t: float | None = None
        self.override_ticks = 0
        self.regen_ticks = 0
        self.last_command_counter: int | None = None
        self.last_engine_counter: int | None = None
        # this tool's own view of the inputs: when each machine message was last accepted
        self.accepted: dict[str, list[float]] = {m: [] for m in MACHINE}
        self.timeout_s = 0.06
        self.lag_s = 0.0
        # --compare-logs: the frames of the current stretch, and the comparison's figures
        self.log_every = 0
        self.log_frames = 20_000
        self.segment: list[tuple[float, int, bytes, dict[str, bool]]] = []
        self.logs_compared = 0
        self.log_frames_compared = 0
        self.log_mismatches = 0
        self.log_decisions_compared = 0
        self.log_commands_compared = 0
        self.logs_refused = 0  # both readers refused the log with the same LogFormatError
        self.compare_crashes = 0
        self.model_path: Path | None = None

    # -- frames -------------------------------------------------------------

    def _advance_clock(self) -> float:
        r = self.rng.random()
        if self.clean:
            r = max(r, 0.005)
        if r < 0.0005:
            return self.t - self.rng.uniform(0.001, 5.0)  # backwards
        if r < 0.0008:
            self.t += self.rng.uniform(1.0, 600.0)  # far forward
        elif r < 0.0009:
            return math.nan
        elif r < 0.005:
            self.t += self.rng.uniform(0.06, 0.5)  # gap
        else:
            self.t += 0.01
        return self.t

    def _make_frame(self, kind: str) -> tuple[int, bytes, dict[str, bool]]:
        rng = self.rng
        flags = {"is_extended": True, "is_remote": False, "is_error": False}
        name = MACHINE[rng.getrandbits(1)]
        if kind == "random":
            extended = rng.random() < 0.8
            can_id = rng.getrandbits(29 if extended else 11)
            flags["is_extended"] = extended
            return can_id, rng.randbytes(rng.randint(0, 8)), flags
        if kind == "j1939":
            return (*self._network_frame(), flags)
        if kind == "replay" and self.history:
            can_id, data = rng.choice(self.history)
            return can_id, data, flags
        can_id, data = self.machine.frame(name)
        if kind in ("good", "replay"):
            self.history.append((can_id, data))
            if len(self.history) > 500:
                del self.history[:250]
            return can_id, data, flags
        frame = bytearray(data)
        pgn = self.machine.pgns[name]
        if kind == "bitflip":
            for _ in range(rng.randint(1, 3)):
                frame[rng.randrange(8)] ^= 1 << rng.randrange(8)
        elif kind == "bad_counter":
            counter = (e2e.read_counter(frame) + rng.choice((0, 0, 4, 7, 12, 15))) % 16
            frame = bytearray(e2e.protect(pgn, frame, counter))
        elif kind == "random_payload_good_crc":
            frame[:6] = rng.randbytes(6)
            frame = bytearray(e2e.protect(pgn, frame, e2e.read_counter(frame)))
        elif kind == "length":
            n = rng.choice((0, 1, 7, 9, 12, 16, 64))
            frame = frame[:n] if n <= 8 else frame + bytearray(rng.randbytes(n - 8))
        elif kind == "other_id":
            choice = rng.randrange(3)
            if choice == 0:
                can_id = (can_id & ~0xFF) | rng.getrandbits(8)  # other source address: same PGN
            elif choice == 1:
                can_id = (can_id & ~0x3FFFF00) | (rng.getrandbits(18) << 8)  # other PGN
            else:
                can_id = self.codec.frame_id("GW_PhaseCommand")  # our own command echoed back
        elif kind == "flags":
            which = rng.choice(("is_remote", "is_error", "is_extended"))
            flags[which] = not flags[which]
        return can_id, bytes(frame), flags

    def _network_frame(self) -> tuple[int, bytes]:
        rng = self.rng
        choice = rng.randrange(5)
        address = rng.choice((OUR_ADDRESS, OUR_ADDRESS, OUR_ADDRESS + 1, rng.getrandbits(8)))
        if choice <= 1:  # Address Claimed (PGN 60928, to all)
            return 0x18EEFF00 | address, rng.getrandbits(64).to_bytes(8, "little")
        if choice == 2:  # Cannot Claim Address (from the null address)
            return 0x18EEFFFE, rng.getrandbits(64).to_bytes(8, "little")
        if choice == 3:  # Request (PGN 59904) to us or to all, for a PGN we answer or not
            to = rng.choice((0xFF, OUR_ADDRESS, address))
            pgn = rng.choice((0xEE00, 0xFEDA, 0xFDC5, 0xFECA, 0xFECB, rng.getrandbits(18)))
            data = pgn.to_bytes(3, "little") + (b"\xff" * 5 if rng.getrandbits(1) else b"")
            return 0x18EA0000 | to << 8 | rng.getrandbits(8), data
        pgn = rng.choice((0xEC00, 0xEB00, 0xE800))  # TP.CM, TP.DT, Acknowledgment
        to = rng.choice((0xFF, OUR_ADDRESS, address))
        return 0x18000000 | pgn << 8 | to << 8 | rng.getrandbits(8), rng.randbytes(8)

    # -- model outputs --------------------------------------------------------

    def _probabilities(self) -> np.ndarray | None:
        r = self.rng.random()
        if r < 0.02:
            return None
        if r < 0.04:
            return np.array([math.nan, 0.5, 0.5])
        if r < 0.05:
            return np.array([-0.2, 0.6, 0.6])
        if r < 0.06:
            return np.array([0.5, 0.5])
        if r < 0.07:
            return np.array([math.inf, 0.0, 0.0])
        if self.rng.random() < 0.01:
            self.model_phase = self.rng.randrange(3)
        p = self.np_rng.dirichlet((1.0, 1.0, 1.0))
        p = 0.3 * p
        p[self.model_phase] += 0.7
        return p

    # -- checks ---------------------------------------------------------------

    def _report(self, what: str, index: int, detail: str) -> None:
        if len(self.reports) < MAX_REPORTS:
            self.reports.append(f"{what} at frame {index} (--seed {self.seed}): {detail}")

    def _agree(self, a: Decoded | Rejected, b: Decoded | Rejected) -> bool:
        if type(a) is not type(b):
            return False
        if isinstance(a, Rejected) and isinstance(b, Rejected):
            return a.reason == b.reason and a.message == b.message
        assert isinstance(a, Decoded) and isinstance(b, Decoded)
        return (
            a.message == b.message
            and a.counter == b.counter
            and a.source_address == b.source_address
            and a.values.keys() == b.values.keys()
            and all(math.isclose(a.values[k], b.values[k], abs_tol=1e-6) for k in a.values)
        )

    def one(self, index: int) -> None:
        if index % STRETCH == 0:
            # Alternate clean and hostile stretches, so recovery to valid is exercised too.
            self.clean = self.rng.random() < CLEAN_SHARE
        kind = "good" if self.clean else self.rng.choices(self.kinds, self.weights)[0]
        self.kind_counts[kind] += 1
        can_id, data, flags = self._make_frame(kind)
        t = self._advance_clock()
        result = self.codec.decode(can_id, data, **flags)
        if not isinstance(result, Decoded | Rejected):
            self.violations += 1
            self._report("decode returned", index, repr(result))
            return
        if self.fast is not None:
            fast = self.fast.decode(can_id, data, **flags)
            if not self._agree(result, fast):
                self.mismatches += 1
                self._report(
                    "decoders disagree",
                    index,
                    f"{can_id:#x} {data.hex()} {flags}: {result} vs {fast}",
                )
        verdict = self.monitor.on_frame(t, result.message, result)
        if verdict.accepted and result.message in MACHINE:
            times = self.accepted[result.message]
            times.append(t)
            if len(times) > 64:
                del times[:32]
        if self.log_every:
            self.segment.append((t, can_id, data, flags))
            if len(self.segment) >= self.log_frames:
                if (index // self.log_frames) % self.log_every == 0:
                    self._compare_engines(index)
                self.segment = []
        if index % 2:
            self._sample(index, self.t)
        if self.driver is not None:
            self._through_pipeline(index, t, can_id, data, flags)

    def attach_pipeline(self, pipeline: Any) -> None:
        """Also feed every frame to a whole Pipeline through the replay TickDriver."""
        from can_gateway.gateway.ticks import TickDriver

        self.pipeline = pipeline
        self.driver = TickDriver(pipeline)
        self.command_pgn = Codec().pgn("GW_PhaseCommand")
        self.engine_id = pipeline.commands.engine_command_id
        self.lag_s = pipeline.supervisor.lag_samples * SAMPLE_PERIOD_S

    def _through_pipeline(
        self, index: int, t: float, can_id: int, data: bytes, flags: dict[str, bool]
    ) -> None:
        assert self.driver is not None
        self.pipeline_frames += 1
        try:
            results = self.driver.frame(Frame(t, can_id, data, **flags))
        except Exception:
            self.pipeline_crashes += 1
            self._report("pipeline crash", index, traceback.format_exc(limit=6))
            return
        for r in results:
            self._check_tick(index, r)

    def _claim_stands(self, r: Any) -> bool:
        """Follow the claim in the tick's J1939 frames; True while commands may go out."""
        node = self.pipeline.node
        if node is None:
            return True
        t = r.decision.t  # the tick's time less a constant lag
        if self.claim_last_t is not None and t < self.claim_last_t:
            self.claim_opened += t - self.claim_last_t  # the node shifts its wait with a step back
        self.claim_last_t = t
        for can_id, data in r.network:
            ours = (can_id >> 8) & 0x3FF00 == 0xEE00 and data == node.config.name.to_bytes()
            if ours and can_id & 0xFF != self.claim_source:  # a new address opens a claim
                self.claim_source, self.claim_opened = can_id & 0xFF, t
        return self.claim_source not in (None, 254) and t - self.claim_opened >= 0.25 - 1e-6

    def _check_tick(self, index: int, r: Any) -> None:
        self.ticks += 1
        stands = self._claim_stands(r)
        if r.command is None and r.engine_command is None and not stands:
            self.held_ticks += 1
            return
        if not stands:
            self.violations += 1
            self._report("a command while the J1939 claim does not stand", index, repr(r))
            return
        if r.command is not None and r.command[0] & 0xFF != self.claim_source:
            self.violations += 1
            self._report("a command from an address not claimed", index, repr(r))
        if r.command is None or not e2e.checksum_ok(self.command_pgn, r.command[1]):
            self.violations += 1
            self._report("bad command frame", index, repr(r))
            return
        frame = r.command[1]
        counter = e2e.read_counter(frame)
        if self.last_command_counter is not None and counter != e2e.next_counter(
            self.last_command_counter
        ):
            self.violations += 1
            self._report("command counter", index, f"{self.last_command_counter} -> {counter}")
        self.last_command_counter = counter
        phase, regen = frame[0] & 0x03, (frame[0] >> 2) & 0x01
        fault = r.decision["fault"]
        override = False
        if self.engine_id is not None:
            if r.engine_command is None or not e2e.j1939_71_ok(*r.engine_command):
                self.violations += 1
                self._report("bad TSC1 frame", index, repr(r))
            else:
                self.engine_commands += 1
                tsc1 = r.engine_command[1]
                override = (tsc1[0] & 0x03) != 0
                tc = tsc1[e2e.J1939_71_BYTE] & 0x0F
                if self.last_engine_counter is not None and tc != (
                    (self.last_engine_counter + 1) % e2e.J1939_71_COUNTER_MODULO
                ):
                    self.violations += 1
                    self._report("TSC1 counter", index, f"{self.last_engine_counter} -> {tc}")
                self.last_engine_counter = tc
        self.regen_ticks += regen
        self.override_ticks += override
        node = self.pipeline.node
        if regen and node is not None and self.claim_source != node.config.preferred_address:
            self.violations += 1
            self._report("RegenEnable 1 away from the preferred address", index, repr(r))
        if override and not regen:
            self.violations += 1
            self._report("TSC1 override without RegenEnable", index, repr(r.decision))
        if (regen or override) and (phase == Phase.UNKNOWN or fault in NO_REGEN_FAULTS):
            self.violations += 1
            self._report("regeneration or override without valid inputs", index, repr(r.decision))
        if fault in INPUT_FAULTS and phase != Phase.UNKNOWN:
            self.violations += 1
            self._report("phase from invalid inputs (pipeline)", index, repr(r.decision))
        if regen or override:
            # the tick's own sample time: the decided sample plus the supervisor's lag
            tick_t = r.decision["t"] + self.lag_s
            stale = [m for m in MACHINE if not self._accepted_within(m, tick_t)]
            if stale:
                self.violations += 1
                self._report("regeneration from stale inputs", index, f"{stale} {r.decision}")

    def _accepted_within(self, message: str, tick_t: float) -> bool:
        """A frame of `message` accepted in [tick_t - timeout, tick_t] (this tool's monitor)."""
        for t in reversed(self.accepted[message]):
            if t <= tick_t + 1e-6:
                return tick_t - t <= self.timeout_s + 1e-6
        return False

    def _compare_engines(self, index: int) -> None:
        """Write the stretch as a candump log; the array and the frame reader (batch and
        stream) must give the same decisions and frames sent. Only a LogFormatError may
        come out, and then the same one from both; anything else is a crash of the
        comparison, so a call the replay API no longer takes cannot pass as equal."""
        import tempfile

        from can_gateway.adapters.logfile import LogFormatError
        from can_gateway.config import Settings
        from can_gateway.replay import pipeline_for, replay_log

        with tempfile.TemporaryDirectory() as tmp:
            log = Path(tmp) / "fuzz.log"
            with log.open("w", encoding="ascii") as f:
                for t, can_id, data, flags in self.segment:
                    if not flags["is_extended"]:
                        ident = f"{can_id & 0x7FF:03X}"
                    else:
                        ident = f"{(can_id | (0x20000000 if flags['is_error'] else 0)):08X}"
                    payload = "R" if flags["is_remote"] else data.hex().upper()
                    f.write(f"({t:.6f}) can0 {ident}#{payload}\n")
            outputs: list[tuple[list[str], list[tuple[float, int, bytes]]] | tuple[str, str]] = []
            for reader in ("arrays", "frames"):
                decisions: list[str] = []
                sent: list[tuple[float, int, bytes]] = []
                try:
                    replay_log(
                        pipeline_for(Settings(), self.model_path, reader),
                        log,
                        reader=reader,
                        on_decision=lambda d, out=decisions: out.append(d.line()),
                        on_command=lambda t, i, b, out=sent: out.append((t, i, b)),
                        notes=[],
                    )
                    outputs.append((decisions, sent))
                except LogFormatError as exc:  # a log format error must be the same in both
                    outputs.append((type(exc).__name__, str(exc)))
                except Exception:
                    self.compare_crashes += 1
                    self._report(f"{reader} replay crash", index, traceback.format_exc(limit=6))
                    return
        self.logs_compared += 1
        self.log_frames_compared += len(self.segment)
        a, b = outputs
        if isinstance(a[0], list):
            self.log_decisions_compared += len(a[0])
            self.log_commands_compared += len(a[1])
        else:
            self.logs_refused += 1
        if a != b:
            self.log_mismatches += 1
            first = next(
                (i for i, (x, y) in enumerate(zip(a[0], b[0], strict=False)) if x != y), None
            )
            self._report(
                "batch != stream",
                index,
                f"decisions {len(a[0])}/{len(b[0])}, first difference at {first}",
            )

    def _sample(self, index: int, t: float) -> None:
        sample = self.monitor.sample(t)
        self.samples += 1
        if sample.valid != (sample.values is not None):
            self.violations += 1
            self._report("sample validity", index, repr(sample))
        if sample.valid:
            self.valid_samples += 1
            assert sample.values is not None
            if not all(math.isfinite(v) for v in sample.values.values()):
                self.violations += 1
                self._report("non-finite valid sample", index, repr(sample))
        out = self.supervisor.step(t, self._probabilities(), sample.valid)
        if not sample.valid and out.phase is not Phase.UNKNOWN:
            self.violations += 1
            self._report("phase from invalid inputs", index, repr(out))
        if {self.previous_phase, out.phase} == {Phase.LOADING, Phase.UNLOADING}:
            self.violations += 1
            self._report("loading <-> unloading", index, repr(out))
        self.previous_phase = out.phase

    def run(self, frames: int, progress: bool) -> tuple[float, float]:
        """(wall seconds, CPU seconds)"""
        start = time.perf_counter()
        cpu0 = time.process_time()
        for index in range(frames):
            try:
                self.one(index)
            except Exception:
                self.crashes += 1
                self._report("crash", index, traceback.format_exc(limit=4))
            if progress and index and index % 100_000 == 0:
                rate = index / (time.perf_counter() - start)
                print(f"  {index:>9,} frames, {rate:,.0f} frames/s", file=sys.stderr)
        return time.perf_counter() - start, time.process_time() - cpu0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument(
        "--pipeline",
        action="store_true",
        help="also run every frame through a whole Pipeline (TickDriver, test suite's tiny model)",
    )
    parser.add_argument(
        "--compare-logs",
        type=int,
        default=0,
        metavar="K",
        help="with --pipeline: every K-th stretch of --log-frames frames replayed by both engines",
    )
    parser.add_argument("--log-frames", type=int, default=20_000)
    parser.add_argument(
        "--j1939",
        type=int,
        default=0,
        metavar="W",
        help="weight of J1939 network-management frames in the mix (the others sum to 100)",
    )
    args = parser.parse_args(argv)

    fuzzer = Fuzzer(args.seed)
    fuzzer.weights[fuzzer.kinds.index("j1939")] = args.j1939
    tmp = None
    if args.pipeline:
        import tempfile

        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from gateway_fixtures import make_tiny_model

        from can_gateway.config import Settings
        from can_gateway.gateway.runtime import build_pipeline

        tmp = tempfile.TemporaryDirectory()
        settings = Settings()
        fuzzer.model_path = make_tiny_model(Path(tmp.name))
        fuzzer.timeout_s = settings.gateway.input_timeout_s
        fuzzer.attach_pipeline(build_pipeline(settings, fuzzer.model_path))
        fuzzer.log_every = args.compare_logs
        fuzzer.log_frames = args.log_frames
    elapsed, cpu = fuzzer.run(args.frames, not args.quiet)
    counts = fuzzer.monitor.counters()
    verdicts = {
        k.removeprefix("verdict."): v for k, v in counts.items() if k.startswith("verdict.")
    }
    if (
        sum(verdicts.values()) != counts["frames"]
        or counts["frames"] != args.frames - fuzzer.crashes
    ):
        fuzzer.violations += 1
        fuzzer.reports.append(
            f"counters do not add up: {counts['frames']} frames, {sum(verdicts.values())} verdicts"
        )

    print(
        f"fuzz: {args.frames:,} frames, seed {args.seed}, {elapsed:.1f} s wall, {cpu:.1f} s CPU: "
        f"{args.frames / elapsed:,.0f} frames/s wall, {args.frames / cpu:,.0f} frames/s of CPU"
    )
    print(f"decoders: cantools{' + fast (compared)' if fuzzer.fast else ''}")
    print("frame kinds: " + ", ".join(f"{k} {v:,}" for k, v in fuzzer.kind_counts.most_common()))
    print(
        "verdicts: "
        + ", ".join(f"{k} {v:,}" for k, v in sorted(verdicts.items(), key=lambda kv: -kv[1]))
    )
    events = {k: v for k, v in counts.items() if k.startswith("event.")}
    print(
        "events: "
        + ", ".join(f"{k.removeprefix('event.')} {v:,}" for k, v in sorted(events.items()))
    )
    if fuzzer.driver is not None:
        pc = fuzzer.pipeline.counters
        rejected = sum(pc.rejected.values())
        print(
            f"pipeline: {fuzzer.ticks:,} ticks, {pc.frames_in:,} frames in, "
            f"{pc.frames_accepted:,} accepted, {rejected:,} rejected, "
            f"{fuzzer.pipeline_crashes} crashes; RegenEnable 1 on {fuzzer.regen_ticks:,} ticks, "
            f"TSC1 override on {fuzzer.override_ticks:,}, {fuzzer.engine_commands:,} TSC1 frames, "
            f"{fuzzer.held_ticks:,} ticks held (J1939 claim)"
        )
        node = ", ".join(f"{k} {v:,}" for k, v in sorted(pc.network_events.items()))
        print(f"j1939: {pc.network_in:,} frames to the node, {pc.network_out:,} sent; {node}")
        # every frame accepted, rejected or (J1939 network management) handed to the node
        if pc.frames_in != fuzzer.pipeline_frames - fuzzer.pipeline_crashes or (
            pc.frames_accepted + rejected + pc.network_in != pc.frames_in
        ):
            fuzzer.violations += 1
            fuzzer.reports.append(
                f"pipeline lost frames: {fuzzer.pipeline_frames:,} fed, {pc.frames_in:,} in, "
                f"{pc.frames_accepted:,} accepted + {rejected:,} rejected + "
                f"{pc.network_in:,} to the J1939 node"
            )
        if fuzzer.log_every:
            print(
                f"batch == stream: {fuzzer.logs_compared} logs ({fuzzer.log_frames_compared:,} "
                f"frames) replayed by both readers, {fuzzer.log_decisions_compared:,} decisions "
                f"and {fuzzer.log_commands_compared:,} frames sent compared, "
                f"{fuzzer.logs_refused} refused alike, {fuzzer.log_mismatches} differ, "
                f"{fuzzer.compare_crashes} replay crashes"
            )
    share = fuzzer.valid_samples / max(fuzzer.samples, 1)
    print(f"samples: {fuzzer.samples:,}, valid {fuzzer.valid_samples:,} ({share:.1%})")
    print(
        f"crashes: {fuzzer.crashes}, invariant violations: {fuzzer.violations}, decoder mismatches: {fuzzer.mismatches}"
    )
    for line in fuzzer.reports:
        print("  " + line)
    if tmp is not None:
        tmp.cleanup()
    failed = (
        fuzzer.crashes
        or fuzzer.pipeline_crashes
        or fuzzer.violations
        or fuzzer.mismatches
        or fuzzer.log_mismatches
        or fuzzer.compare_crashes
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
