"""The one place that wires the gateway: frames in, decisions and commands out.

Synchronous, no I/O, no clock: every call takes the time as an argument. The
live service (can_gateway.live.service), replay (cli/replay.py) and the tests drive
the very same `Pipeline`, through the same `TickDriver`, so a log replayed
gives the decisions the live gateway gave.

    frame -> decode + validate (codec, source-address filter, input monitor)
    tick  -> sample of the latest valid values -> per-machine calibration
          -> input-envelope guard (core/ood.py) + features window -> scorer
          -> supervisor -> strategy -> GW_PhaseCommand (counter + CRC)
                                    -> engine speed request -> TSC1 (J1939-71 counter + checksum)

TSC1 (settings [engine], on by default) goes to the engine's address every tick
beside GW_PhaseCommand, through the same encoder and frame cache; its override
is on only in a tick whose RegenEnable is 1 (core.strategy.EngineSpeedRequest),
so every fault, an unknown phase and RegenEnable 0 send it off (mode 0).

A sample the guard flags keeps filling the features window (the inputs are
valid, only foreign) but its decision is fault out_of_distribution: phase
unknown, RegenEnable 0, FaultCode 7, and the supervisor is told the inputs are
not valid (FaultCode.OUT_OF_DISTRIBUTION).

A streaming model (`stream_scorer`, adapters/stream_scorer.py) replaces the
window scorer: every valid sample is one step call with the model's state
carried; the state is reset wherever the features window restarts
(`reset_inputs`: invalid inputs, gaps, clock steps, and at the start), and its
output is used from the sample that would complete a window on (`starting`
before, as for a windowed model).

The J1939 node (core/j1939.py, settings [j1939] enabled, on by default) is part of the
same per-tick path, so a replayed log claims, answers and reports as live did:

    frame -> a J1939 network-management frame (Address Claimed, Request, TP,
             Acknowledgment) is kept for the node, not decoded
    tick  -> decide(): node.start at the first tick, node.on_frame for the frames kept,
             node.set_faults(the tick's faults: DM1), node.poll -> TickResult.network
          -> GW_PhaseCommand and TSC1 only while node.may_send_commands (the claim stands,
             250 ms after Address Claimed), from the node's address; held back otherwise
             (counters.commands_held), the decision is made and returned all the same
          -> the node without its preferred address: fault address_lost, RegenEnable 0

What does not belong here: sockets, asyncio, files, wall clocks, printing.
Things worth telling the operator (bus fault changes, clock jumps) are queued
as `Event`s that the caller logs.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from can_gateway import __version__
from can_gateway.config import Settings, j1939_node_config
from can_gateway.core import e2e
from can_gateway.core.contracts import (
    CheckedFrame,
    Decision,
    Decoded,
    Event,
    FaultCode,
    Frame,
    FrameCodec,
    Rejected,
    RejectReason,
)
from can_gateway.core.cycles import Cycle, CycleTracker
from can_gateway.core.energy import RegenAccount, ShaftParams
from can_gateway.core.energy_kernel import AccountKernel, AccountKernelFunction
from can_gateway.core.features import FeatureSpec, LowPass
from can_gateway.core.j1939 import (
    FAULT_DTCS,
    NULL_ADDRESS,
    J1939Node,
    NodeEvent,
    Pgn,
)
from can_gateway.core.monitor import InputMonitor, MonitorConfig
from can_gateway.core.signals import (
    INPUT_SIGNALS,
    Direction,
    Phase,
)
from can_gateway.core.strategy import (
    OVERRIDE_OFF,
    EngineRequest,
    EngineSpeedRequest,
    RegenStrategy,
    Strategy,
    StrategyConfig,
)
from can_gateway.core.strategy_kernel import (
    EngineRequestKernel,
    EngineRequestKernelFunction,
    StrategyKernel,
    StrategyKernelFunction,
)
from can_gateway.core.supervisor import PhaseSupervisor, SupervisedPhase, SupervisorConfig
from can_gateway.core.supervisor_kernel import SuperviseKernel, SupervisorKernel
from can_gateway.gateway.commands import CommandEncoder
from can_gateway.gateway.feeds import ArrayFeed, ScoreOutcome, Scorer, StepScorer, TickFeed

BUS_FAULT_HOLD_S = 1.0  # error frames keep RegenEnable 0 this long after the last one

# SocketCAN error-frame classes (linux/can/error.h), in the identifier of an error frame.
_CAN_ERR_CRTL = 0x004
_CAN_ERR_BUSOFF = 0x040
_CAN_ERR_BUSERROR = 0x080
_CAN_ERR_RESTARTED = 0x100
_CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20
_CAN_ERR_CRTL_WARNING = 0x04 | 0x08


class GuardVerdict(Protocol):
    @property
    def ood(self) -> bool: ...
    @property
    def signal(self) -> str | None: ...
    @property
    def check(self) -> str | None: ...
    @property
    def value(self) -> float: ...
    @property
    def limit(self) -> float: ...


class InputGuard(Protocol):
    """What the pipeline needs of an out-of-distribution guard (core.ood.OodGuard is one)."""

    def step(self, t: float, values: Sequence[float]) -> GuardVerdict: ...
    def reset(self) -> None: ...


class TickResult(NamedTuple):
    decision: Decision  # DESIGN.md decisions contract
    command: tuple[int, bytes] | None  # (29-bit id, 8 bytes) to send, None: send nothing
    engine_command: tuple[int, bytes] | None = None  # TSC1 after it, None: TSC1 off or failed
    # The J1939 node's frames of this tick (Address Claimed, answers, NACK, DM1, BAM), in
    # order, sent before the command.
    network: tuple[tuple[int, bytes], ...] = ()


# J1939 network management the pipeline hands to its node instead of the codec (by PDU
# format, the identifier's bits 16-23; data page 0): Acknowledgment, Request, TP.DT, TP.CM,
# Address Claimed.
NETWORK_PGNS = frozenset(
    {Pgn.ACKNOWLEDGMENT, Pgn.REQUEST, Pgn.TP_DT, Pgn.TP_CM, Pgn.ADDRESS_CLAIMED}
)
_NETWORK_PF = frozenset(p >> 8 for p in NETWORK_PGNS)
# What the node sends (TickResult.network): network management, identification, DM1/DM2.
NODE_TX_PGNS = frozenset(
    {
        Pgn.ACKNOWLEDGMENT,
        Pgn.TP_DT,
        Pgn.TP_CM,
        Pgn.ADDRESS_CLAIMED,
        Pgn.ECU_ID,
        Pgn.DM1,
        Pgn.DM2,
        Pgn.SOFTWARE_ID,
    }
)


def is_network_frame(can_id: int) -> bool:
    """A J1939 network-management identifier (NETWORK_PGNS, any source and destination)."""
    return ((can_id >> 16) & 0x3FF) in _NETWORK_PF and can_id < (1 << 29)


def node_event(event: NodeEvent) -> Event:
    """A node's event as a pipeline Event: `j1939_<kind>` with the address (and contender)."""
    detail: dict[str, Any] = {"address": None if event.address is None else f"{event.address:#04x}"}
    if event.contender is not None:
        detail["contender_name"] = f"{event.contender.to_int():#018x}"
    return Event(event.t, f"j1939_{event.kind.value}", detail)


class _Acted(NamedTuple):
    """A tick after the strategy and the J1939 node: what the later stages take."""

    supervised: SupervisedPhase
    fault: FaultCode | None
    phase_value: int
    regen: bool
    power: float  # kW sent as the power limit (0 without RegenEnable)
    may_command: bool  # the node's claim stands (or there is no node)
    address: int | None  # the node's address after this tick (None: none, or no node)
    network: list[tuple[int, bytes]]  # the node's frames of this tick


class PreparedTick(NamedTuple):
    """What stage 1 of a tick found: the inputs' state and where its window went."""

    t: float
    sample_t: float
    valid: bool
    fault: FaultCode | None
    window_row: int | None  # batch row holding this tick's window, None: no window
    speed_kmh: float
    accel_mps2: float
    boom_dp_bar: float
    direction: Direction
    bus_fault: bool
    ood: bool = False  # valid inputs outside the model's training envelope
    # J1939 network-management frames received since the last tick: (t, can_id, data)
    network: tuple[tuple[float, int, bytes], ...] = ()


_PHASES = tuple(Phase)
_LABELS = tuple(p.label for p in Phase)
_DIRECTIONS = {float(d.value): d for d in Direction}


def error_frame_kind(can_id: int, data: bytes | bytearray) -> str:
    """A short name for what a python-can error frame reports."""
    if can_id & _CAN_ERR_BUSOFF:
        return "bus_off"
    if can_id & _CAN_ERR_RESTARTED:
        return "restarted"
    if can_id & _CAN_ERR_CRTL and len(data) > 1:
        if data[1] & _CAN_ERR_CRTL_PASSIVE:
            return "error_passive"
        if data[1] & _CAN_ERR_CRTL_WARNING:
            return "error_warning"
        return "controller_problem"
    if can_id & _CAN_ERR_BUSERROR:
        return "bus_error"
    return "error_frame"


# --------------------------------------------------------------------------- parts
def _make_monitor(settings: Settings, codec: FrameCodec) -> InputMonitor:
    """The safety engineer's E2E / timeout / plausibility monitor, from the gateway settings."""
    period = settings.gateway.tick_period_s
    config = MonitorConfig(
        timeout_s=settings.gateway.input_timeout_s,
        timeout_cycles=max(1, round(settings.gateway.input_timeout_s / period)),
        recovery_samples=settings.gateway.recovery_samples,
    )
    return InputMonitor(codec.message_specs(), config)


def _shaft_params(settings: Settings) -> ShaftParams:
    engine = settings.engine
    return ShaftParams(
        inertia_kgm2=engine.inertia_kgm2,
        working_speed_rpm=engine.working_speed_rpm,
        max_speed_rpm=engine.max_speed_rpm,
        aux_power_w=engine.aux_power_kw * 1e3,
    )


def _make_strategy(config: Settings) -> Strategy:
    return RegenStrategy(StrategyConfig(scope=config.strategy.scope))


def _calibration_pairs(settings: Settings) -> list[tuple[float, float]] | None:
    """(gain, offset) per input in INPUT_SIGNALS order from settings [calibration]; None: identity."""
    if settings.calibration is None:
        return None
    pairs = settings.calibration.pairs()
    if all(pair == (1.0, 0.0) for pair in pairs.values()):
        return None
    return [pairs.get(name, (1.0, 0.0)) for name in INPUT_SIGNALS]


# --------------------------------------------------------------------------- pipeline
@dataclass
class PipelineCounters:
    frames_in: int = 0
    frames_accepted: int = 0
    frames_out: int = 0
    ticks: int = 0
    predictions: int = 0
    error_frames: int = 0
    model_errors: int = 0
    network_in: int = 0  # J1939 network-management frames handed to the node
    network_out: int = 0  # frames the node sent (TickResult.network)
    commands_held: int = 0  # GW_PhaseCommand/TSC1 not sent: the node's claim did not stand
    rejected: dict[str, int] = field(default_factory=dict)
    phase_ticks: dict[str, int] = field(default_factory=dict)
    fault_ticks: dict[str, int] = field(default_factory=dict)  # decisions per fault code

    clock_events: dict[str, int] = field(default_factory=dict)
    network_events: dict[str, int] = field(default_factory=dict)  # J1939 node events by kind
    y_cycles: int = 0  # Y cycles completed (core/cycles.py: loading, re-digs merged, unloading)

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def clock(self, event: str) -> None:
        self.clock_events[event] = self.clock_events.get(event, 0) + 1

    @property
    def out_of_distribution(self) -> int:
        """Decisions whose inputs were outside the model's training envelope."""
        return self.fault_ticks.get("out_of_distribution", 0)


class Pipeline:
    """Frames and ticks in, decisions and commands out. Never raises on bad input."""

    def __init__(
        self,
        config: Settings,
        codec: FrameCodec,
        scorer: Scorer | None,
        *,
        spec: FeatureSpec,
        stream_scorer: StepScorer | None = None,
        supervisor: PhaseSupervisor | None = None,
        strategy: Strategy | None = None,
        monitor: InputMonitor | None = None,
        perf_counter: Callable[[], float] | None = None,
        on_inference: Callable[[float], None] | None = None,
        on_sample: Callable[[float, list[float] | None], None] | None = None,
        ood_guard: InputGuard | None = None,
        max_batch: int = 256,
        array_feed: bool = False,
    ) -> None:
        if tuple(spec.signals) != INPUT_SIGNALS:
            raise ValueError(
                f"model inputs {list(spec.signals)} differ from the DBC mapping {list(INPUT_SIGNALS)}"
            )
        codec.check_inputs(INPUT_SIGNALS)  # the model's inputs must be where the codec reads
        self.config = config
        self.codec = codec
        self.machine_messages = tuple(codec.machine_messages)
        # The model's side of a tick (feeds.py): windows per sample (live), or per batch on
        # arrays (replay of a log); the same outputs either way.
        self.feed: TickFeed = (ArrayFeed if array_feed else TickFeed)(
            spec,
            scorer,
            stream_scorer,
            max_batch=max_batch,
            on_step_error=self._step_error,
            perf_counter=perf_counter,
            on_inference=on_inference,
        )
        self.spec = spec
        self.period = config.gateway.tick_period_s
        # Concrete types, not Any, so mypy checks every call on them (compiled: no faster, measured).
        self.supervisor: PhaseSupervisor = (
            supervisor if supervisor is not None else PhaseSupervisor(SupervisorConfig())
        )
        self.strategy: Strategy = strategy if strategy is not None else _make_strategy(config)
        self.monitor: InputMonitor = (
            monitor if monitor is not None else _make_monitor(config, codec)
        )
        # Estimated energy recovered per Y cycle, sent as RecoveredEnergyCycle.
        shaft = _shaft_params(config)
        self.regen_account = RegenAccount(shaft=shaft)
        # TSC1 to the engine; None when [engine] tsc1 is off (then only RegenEnable is sent).
        self.engine_request = EngineSpeedRequest(shaft) if config.engine.tsc1 else None
        self.counters = PipelineCounters()
        self.events: list[Event] = []
        self.commands = CommandEncoder(codec, config, self.counters, self.events)
        # The gateway's J1939 node ([j1939] enabled, the default); None: no claim, commands
        # from the first tick.
        self.node: J1939Node | None = (
            J1939Node(j1939_node_config(config, f"can-gateway {__version__}"))
            if config.j1939.enabled
            else None
        )
        self._node_started = False
        self._node_faults: frozenset[FaultCode] | None = None  # last handed to set_faults
        self._network_in: list[tuple[float, int, bytes]] = []
        self.decide_events: list[Event] = []  # made in decide, apart from `events`: drain_events
        self.cycles = CycleTracker()  # the Y cycles of the decisions (a y_cycle event each)
        # Sees each 50 Hz sample as it came off the bus, before calibration (None: invalid).
        self._on_sample = on_sample
        # Per-machine calibration (settings [calibration]): (gain, offset) per input, or None.
        self._calibration = _calibration_pairs(config)
        # None: the model's sidecar has no input envelope, the guard is off.
        self.ood_guard = ood_guard
        self.ood_active = False
        self._source_addresses = frozenset(config.bus.source_addresses)

        self.max_batch = max_batch
        self._speed_index = INPUT_SIGNALS.index("VehicleSpeed")
        self._direction_index = INPUT_SIGNALS.index("DirectionSelector")
        self._boom_index = INPUT_SIGNALS.index("BoomCylPressureDiff")
        self._nan_probabilities = np.full(3, np.nan)
        self._supervisor_kernel: SupervisorKernel | None = None  # use_supervisor_kernel
        self._account_kernel: AccountKernel | None = None  # use_account_kernel
        self._strategy_kernel: StrategyKernel | None = None  # use_strategy_kernel
        self._engine_kernel: EngineRequestKernel | None = None  # use_engine_request_kernel
        self._speed_filtered: float | None = None
        self._accel = 0.0
        self._accel_alpha = spec.alpha
        self._bus_fault_until = -math.inf
        self._bus_fault_kind: str | None = None
        self.last_accepted: str | None = None  # message name of the last frame on_frame took
        self._now = 0.0

    # ---------------------------------------------------------------- frames
    def on_frame(self, frame: Frame, checked: CheckedFrame | None = None) -> bool:
        """Decode and validate one received frame; True when its values were taken.

        `checked`: what a reader of arrays found this frame to be (intact, plausible, the
        next of its message: replay/arrays.py); the monitor books it without decoding it
        again while its message is in the steady state, else it is judged in full.
        Every rejected frame is counted under exactly one reason; nothing raises.
        """
        counters = self.counters
        counters.frames_in += 1
        t = frame.t
        # t differs from the stamp when the TickDriver clamped a late frame: judge it in full
        if (
            checked is not None
            and t == checked.t
            and self.monitor.accept_steady(
                t, checked.message, checked.counter, checked.values, checked.previous_t
            )
        ):
            counters.frames_accepted += 1
            self.last_accepted = checked.message
            return True
        if (
            self.node is not None
            and frame.is_extended
            and not frame.is_remote
            and not frame.is_error
            and is_network_frame(frame.can_id)
        ):
            counters.network_in += 1  # for the node, at the next tick (decide)
            self._network_in.append((t, frame.can_id, bytes(frame.data)))
            return False
        try:
            if frame.is_error:
                self._on_error_frame(t, frame.can_id, frame.data)
                result: Decoded | Rejected = Rejected(RejectReason.ERROR_FRAME)
            else:
                result = self.codec.decode(
                    frame.can_id,
                    frame.data,
                    is_extended=frame.is_extended,
                    is_remote=frame.is_remote,
                )
                if type(result) is Decoded:
                    if (
                        self._source_addresses
                        and result.source_address not in self._source_addresses
                    ):
                        result = Rejected(
                            RejectReason.SOURCE_ADDRESS,
                            result.message,
                            f"{result.source_address:#x}",
                        )
                    elif result.message not in self.machine_messages:
                        # A DBC message that is not an input (another gateway's command): not ours to read.
                        result = Rejected(
                            RejectReason.UNKNOWN_ID, result.message, "not an input message"
                        )
            verdict = self.monitor.on_frame(t, result.message, result)
        except Exception as exc:  # one odd frame must never take the gateway down
            counters.reject("internal_error")
            self.events.append(Event(t, "frame_error", {"error": f"{type(exc).__name__}: {exc}"}))
            return False
        if type(result) is Rejected:
            counters.reject(result.reason.value)
            return False
        if not verdict.accepted:
            counters.reject(str(verdict.reason))
            return False
        counters.frames_accepted += 1
        self.last_accepted = result.message
        return True

    @property
    def has_steady_runs(self) -> bool:
        """Whether the array reader may book steady runs (replay/steady.py) into this
        pipeline: only the array feed takes a block of samples (prepare_steady)."""
        return isinstance(self.feed, ArrayFeed)

    @property
    def bus_fault_held_until(self) -> float | None:
        """Until when a bus fault is held (-inf: none), for a steady run of the array
        reader; None while a bus fault's clearing is still to be reported."""
        return self._bus_fault_until if self._bus_fault_kind is None else None

    def book_steady_frames(self, frames: int, last_message: str) -> None:
        """Frames a steady run took (replay/steady.py), counted as on_frame counts them."""
        self.counters.frames_in += frames
        self.counters.frames_accepted += frames
        self.last_accepted = last_message

    def _on_error_frame(self, t: float, can_id: int, data: bytes | bytearray) -> None:
        self.counters.error_frames += 1
        kind = error_frame_kind(can_id, data)
        if kind == "restarted":
            self._bus_fault_until = -math.inf
        else:
            self._bus_fault_until = t + BUS_FAULT_HOLD_S
        if kind != self._bus_fault_kind:
            self.events.append(Event(t, "bus_fault", {"kind": kind}))
            self._bus_fault_kind = kind

    # ---------------------------------------------------------------- ticks
    def reset_inputs(self) -> None:
        """Forget the input history (after a clock jump): the window refills before the model runs."""
        self.feed.reset()
        self._speed_filtered = None
        self._accel = 0.0

    def tick(self, t: float) -> TickResult:
        """The 50 Hz step at time `t`: decides about the sample of the frames received in [t - period, t)."""
        prepared = self.prepare(t, 0)
        probabilities = None
        if prepared.window_row is not None:
            scored = self.score_rows(1)
            probabilities = scored[0].tolist() if scored is not None else None
        return self.decide(prepared, probabilities)

    @property
    def tick_t(self) -> float:
        """The time of the tick prepare() last took (a scorer called for that tick may read it)."""
        return self._now

    @property
    def decision_lag_s(self) -> float:
        """From a decision's `t` (the sample it is about) to the tick that made it: one period,
        the model's look-ahead and the supervisor's fixed lag."""
        lag = self.supervisor.lag_samples
        return self.period * (1 + lag) + self.spec.delay_s

    # A tick in two stages, so replay can score many windows in one model call: `prepare`
    # depends only on frames (inputs, features), `decide` on what the model said and on
    # the supervisor's and strategy's own state. tick() == decide(prepare(), score).
    def prepare(self, t: float, row: int, sampled: list[float] | None = None) -> PreparedTick:
        """Stage 1: sample the inputs, push the features; a full window goes into batch row `row`.

        `sampled`: the valid sample the monitor would give at `t` (INPUT_SIGNALS' values in
        order), already booked with it by the array reader's steady runs
        (replay/steady.py); the monitor is then not asked again."""
        self.counters.ticks += 1
        self._now = t
        sample_t = round(t - self.period - self.spec.delay_s, 6)
        bus_fault = t < self._bus_fault_until
        if not bus_fault and self._bus_fault_kind is not None:
            # Here, not in decide(): in a replay batch the frames have run ahead of decide.
            self.events.append(Event(t, "bus_fault_cleared", {"kind": self._bus_fault_kind}))
            self._bus_fault_kind = None
        fault: FaultCode | None = None
        if sampled is not None:
            valid, row_values = True, sampled
        else:
            try:
                inputs = self.monitor.sample(t)
                values, valid, fault = inputs.values, bool(inputs.valid), inputs.fault
            except Exception as exc:
                self.events.append(
                    Event(t, "monitor_error", {"error": f"{type(exc).__name__}: {exc}"})
                )
                values, valid, fault = None, False, FaultCode.INPUT_INVALID
            if valid and values is not None:
                try:
                    row_values = [float(values[name]) for name in INPUT_SIGNALS]
                except (KeyError, TypeError, ValueError):
                    valid, fault = False, FaultCode.INPUT_INVALID
            else:
                valid = False
        if self._on_sample is not None:
            self._on_sample(sample_t, row_values if valid else None)
        if valid:
            calibration = self._calibration
            if calibration is not None:
                row_values = [v * g + o for v, (g, o) in zip(row_values, calibration, strict=True)]
            ood = False
            if self.ood_guard is not None:
                ood = self._guard(sample_t, row_values)
                if ood:
                    fault = FaultCode.OUT_OF_DISTRIBUTION
            window_row = self.feed.push(row_values, row)
            return self._valid_tick(t, sample_t, fault, window_row, row_values, bus_fault, ood)
        self.reset_inputs()
        return PreparedTick(
            t,
            sample_t,
            False,
            fault,
            None,
            0.0,
            0.0,
            0.0,
            Direction.NOT_AVAILABLE,
            bus_fault,
            network=self._take_network(),
        )

    def prepare_steady(
        self,
        ticks: Sequence[float],
        samples: npt.NDArray[np.float64],
        row: int,
        max_rows: int,
        max_ticks: int,
        low_pass: LowPass,
    ) -> list[PreparedTick]:
        """`prepare(t, row, sampled)` of the first ticks of a steady run (replay/steady.py):
        every sample valid, no bus fault; their features filtered in one call of
        `low_pass`. As many ticks as fill at most `max_rows` batch rows and `max_ticks`
        ticks (the TickDriver's batch); returns their PreparedTicks, in order. Only a
        pipeline with the array feed has steady runs (`has_steady_runs`)."""
        feed = self.feed
        assert isinstance(feed, ArrayFeed), "steady runs need the array feed"
        before = feed.samples_before_window()
        m = min(len(ticks), max_ticks, before + max_rows)
        raw = samples[:m]
        calibration = self._calibration
        block = raw
        if calibration is not None:
            gains = np.array([g for g, _ in calibration])
            offsets = np.array([o for _, o in calibration])
            block = raw * gains + offsets  # per value v * g + o, as prepare()
        feed.push_block(block, low_pass)
        on_sample = self._on_sample
        raw_rows = raw.tolist() if on_sample is not None else []
        rows = block.tolist()
        out = []
        guard = self.ood_guard
        counters = self.counters
        period, delay = self.period, self.spec.delay_s
        for k in range(m):
            t = ticks[k]
            values = rows[k]
            counters.ticks += 1
            self._now = t
            sample_t = round(t - period - delay, 6)
            if on_sample is not None:
                on_sample(sample_t, raw_rows[k])
            ood = False
            fault = None
            if guard is not None:
                ood = self._guard(sample_t, values)
                if ood:
                    fault = FaultCode.OUT_OF_DISTRIBUTION
            window_row = row + (k - before) if k >= before else None
            out.append(self._valid_tick(t, sample_t, fault, window_row, values, False, ood))
        return out

    def _valid_tick(
        self,
        t: float,
        sample_t: float,
        fault: FaultCode | None,
        window_row: int | None,
        values: list[float],
        bus_fault: bool,
        ood: bool,
    ) -> PreparedTick:
        """The PreparedTick of a valid sample: its acceleration updated, the node's frames
        received since the last tick taken."""
        speed = values[self._speed_index]
        self._update_accel(speed)
        return PreparedTick(
            t,
            sample_t,
            True,
            fault,
            window_row,
            speed,
            self._accel,
            values[self._boom_index],
            _DIRECTIONS.get(values[self._direction_index], Direction.NOT_AVAILABLE),
            bus_fault,
            ood,
            self._take_network(),
        )

    def _take_network(self) -> tuple[tuple[float, int, bytes], ...]:
        """The network-management frames received for this tick (its node's input)."""
        if not self._network_in:
            return ()
        frames, self._network_in = tuple(self._network_in), []
        return frames

    def _guard(self, sample_t: float, row_values: list[float]) -> bool:
        """Run the input-envelope guard on one valid sample; events on entering and leaving."""
        assert self.ood_guard is not None
        try:
            verdict = self.ood_guard.step(sample_t, row_values)
            ood = bool(verdict.ood)
        except Exception as exc:  # a broken guard must not take the gateway down: fail safe
            self.events.append(
                Event(sample_t, "ood_guard_error", {"error": f"{type(exc).__name__}: {exc}"})
            )
            return True
        if ood != self.ood_active:
            self.ood_active = ood
            if ood:
                detail = {
                    "signal": verdict.signal,
                    "check": verdict.check,
                    "value": round(float(verdict.value), 2),
                    "limit": round(float(verdict.limit), 2),
                }
                self.events.append(Event(sample_t, "out_of_distribution", detail))
            else:
                self.events.append(Event(sample_t, "out_of_distribution_cleared", {}))
        return ood

    def score_rows(self, n: int) -> np.ndarray | None:
        """Run the model over batch rows 0..n-1; None when it failed (a model fault, not a crash)."""
        return self.accept_scores(self.feed.score(n), n)

    def take_rows(self, n: int) -> np.ndarray:
        """Hand rows 0..n-1 to a scorer running elsewhere; prepare() goes on in the spare buffer."""
        return self.feed.take(n)

    def _step_error(self, error: BaseException) -> None:
        """A streaming model failed on a warm-up step: a model fault, counted at once."""
        self.accept_scores(error, 0)

    def accept_scores(self, out: ScoreOutcome, n: int) -> np.ndarray | None:
        """Check what the scorer returned for n windows (or the exception it raised)."""
        if isinstance(out, BaseException):
            self.counters.model_errors += 1
            self.events.append(
                Event(self._now, "model_error", {"error": f"{type(out).__name__}: {out}"})
            )
            return None
        out = np.asarray(out)
        self.counters.predictions += n
        if out.shape != (n, 3):
            return None
        if out.dtype != np.float32 and out.dtype != np.float64:
            out = out.astype(np.float64)
        # Rows are read through tolist(): Python floats, exact for float32 as for float64.
        return out

    def decide(
        self, prepared: PreparedTick, probabilities: np.ndarray | list[float] | None
    ) -> TickResult:
        """Stage 2: supervisor, strategy and the command for one prepared tick."""
        if self._supervisor_kernel is not None:
            scored = None if probabilities is None else np.asarray(probabilities).reshape(1, -1)
            if scored is not None and prepared.window_row is not None:
                prepared = prepared._replace(window_row=0)
            return self._decide_batch_kernel((prepared,), scored)[0]
        fault, inputs_ok, supervised = self._supervise(prepared, probabilities)
        return self._act(prepared, fault, inputs_ok, supervised)

    def _supervise(
        self, prepared: PreparedTick, probabilities: np.ndarray | list[float] | None
    ) -> tuple[FaultCode | None, bool, SupervisedPhase]:
        """The model's outcome and PhaseSupervisor's step for one tick: (fault before the
        supervisor, inputs fit to decide on, the supervised phase)."""
        fault, inputs_ok = self._model_outcome(prepared, probabilities is not None)
        if prepared.window_row is not None and probabilities is None:
            probabilities = self._nan_probabilities  # the supervisor's model-fault path
        input_fault = fault if fault is not None else FaultCode.INPUT_INVALID
        supervised = self.supervisor.step(prepared.sample_t, probabilities, inputs_ok, input_fault)
        return fault, inputs_ok, supervised

    def decide_batch(
        self, pending: Sequence[PreparedTick], scored: np.ndarray | None
    ) -> list[TickResult]:
        """Stage 2 for prepared ticks in order, `scored` holding the model's rows for their
        windows (None: the model failed on them). Each stage takes the whole batch in turn:
        none reads a later stage's output of the same tick."""
        if self._supervisor_kernel is not None:
            return self._decide_batch_kernel(pending, scored)
        rows = scored.tolist() if scored is not None else None  # Python floats, once per batch
        faults: list[FaultCode | None] = []
        fit: list[bool] = []
        supervised: list[SupervisedPhase] = []
        for p in pending:
            row = p.window_row
            fault, inputs_ok, s = self._supervise(
                p, rows[row] if rows is not None and row is not None else None
            )
            faults.append(fault)
            fit.append(inputs_ok)
            supervised.append(s)
        return self._act_batch(pending, faults, fit, supervised)

    def use_supervisor_kernel(self, kernel: SuperviseKernel) -> None:
        """Decide batches with the supervisor as an array kernel (replay of a log: one call a
        batch; `kernel` is core.supervisor_kernel.supervise or its compiled form), the
        supervisor's configuration as it is. Before the first tick: the kernel's state is
        then the supervisor's, and decide() goes through it too."""
        self._before_the_first_tick("use_supervisor_kernel")
        self._supervisor_kernel = SupervisorKernel(self.supervisor.config, kernel)

    def use_strategy_kernel(self, kernel: StrategyKernelFunction) -> bool:
        """Run the strategy as an array kernel (core.strategy_kernel.strategy or its compiled
        form), one call a batch, when the strategy is one the kernel restates (a
        RegenStrategy with its own estimate); False, and nothing changed, when it is not.
        Before the first tick, as use_supervisor_kernel."""
        self._before_the_first_tick("use_strategy_kernel")
        self._strategy_kernel = StrategyKernel.for_strategy(self.strategy, kernel)
        return self._strategy_kernel is not None

    def use_engine_request_kernel(self, kernel: EngineRequestKernelFunction) -> None:
        """TSC1's request as an array kernel (core.strategy_kernel.engine_request or its
        compiled form), one call a batch; nothing when TSC1 is off. Before the first tick."""
        self._before_the_first_tick("use_engine_request_kernel")
        if self.engine_request is not None:
            self._engine_kernel = EngineRequestKernel(self.engine_request, kernel)

    def use_account_kernel(self, kernel: AccountKernelFunction) -> None:
        """Keep the energy account with an array kernel (core.energy_kernel.account or its
        compiled form), one call a batch; before the first tick, as use_supervisor_kernel.
        `regen_account` keeps its public figures."""
        self._before_the_first_tick("use_account_kernel")
        self._account_kernel = AccountKernel(self.regen_account, kernel)

    def _before_the_first_tick(self, what: str) -> None:
        """A kernel's state starts where the object's does: only before the first tick."""
        if self.counters.ticks:
            raise RuntimeError(f"{what}: the pipeline has already ticked")

    def _decide_batch_kernel(
        self, pending: Sequence[PreparedTick], scored: np.ndarray | None
    ) -> list[TickResult]:
        """decide_batch with the supervisor kernel: the model's outcomes of every tick, the
        supervisor over all of them in one call, then the later stages (_act_batch)."""
        kernel = self._supervisor_kernel
        assert kernel is not None
        n = len(pending)
        t = np.empty(n)
        given = np.zeros(n, dtype=np.bool_)
        inputs_ok = np.zeros(n, dtype=np.bool_)
        input_fault = np.empty(n, dtype=np.int64)
        probabilities = np.full((n, 3), np.nan)  # a window without an answer: the model fault
        faults: list[FaultCode | None] = []
        rows: list[int] = []
        windows: list[int] = []
        for i, p in enumerate(pending):
            row = p.window_row
            fault, ok = self._model_outcome(p, scored is not None)
            t[i] = p.sample_t
            inputs_ok[i] = ok
            input_fault[i] = fault if fault is not None else FaultCode.INPUT_INVALID
            faults.append(fault)
            if row is not None:
                given[i] = True
                if scored is not None:
                    rows.append(i)
                    windows.append(row)
        if rows:
            probabilities[rows] = scored[windows]  # type: ignore[index]
        supervised = kernel.run(t, given, probabilities, inputs_ok, input_fault)
        return self._act_batch(pending, faults, inputs_ok.tolist(), supervised)

    @staticmethod
    def _model_outcome(prepared: PreparedTick, scored: bool) -> tuple[FaultCode | None, bool]:
        """The tick's fault before the supervisor and whether its inputs are fit to decide on
        (`scored`: the model gave this tick's window an answer, when it had a window)."""
        # Foreign inputs are no inputs to decide on: the supervisor and the strategy see them
        # as invalid (FaultCode.OUT_OF_DISTRIBUTION); the features window keeps filling.
        if prepared.window_row is not None and not scored:
            return FaultCode.MODEL_FAULT, prepared.valid  # the model fault is the one to report
        return prepared.fault, prepared.valid and not prepared.ood

    def _act(
        self,
        prepared: PreparedTick,
        fault: FaultCode | None,
        inputs_ok: bool,
        supervised: SupervisedPhase,
    ) -> TickResult:
        """After the supervisor, for one tick: _act_batch of one."""
        return self._act_batch((prepared,), (fault,), (inputs_ok,), (supervised,))[0]

    def _act_batch(
        self,
        pending: Sequence[PreparedTick],
        faults: Sequence[FaultCode | None],
        inputs_ok: Sequence[bool],
        supervised: Sequence[SupervisedPhase],
    ) -> list[TickResult]:
        """After the supervisor, stage by stage over the ticks in order: the strategy, the
        J1939 node, TSC1, the energy account, then the decisions and their commands. No
        stage reads a later one's output of the same tick, so each may take the batch."""
        commands = self._strategy(pending, inputs_ok, supervised)
        acted = [
            self._node(p, f, ok, s, c)
            for p, f, ok, s, c in zip(pending, faults, inputs_ok, supervised, commands, strict=True)
        ]
        engines = self._engine_requests(pending, acted)
        energies = self._account(pending, acted, engines)
        return [
            self._decision_and_commands(p, a, e, kj)
            for p, a, e, kj in zip(pending, acted, engines, energies, strict=True)
        ]

    def _strategy(
        self,
        pending: Sequence[PreparedTick],
        inputs_ok: Sequence[bool],
        supervised: Sequence[SupervisedPhase],
    ) -> list[tuple[bool, float]]:
        """The strategy over the ticks: (RegenEnable, power limit kW) of each."""
        kernel = self._strategy_kernel
        if kernel is not None:
            n = len(pending)
            enable, power = kernel.run(
                np.fromiter((p.sample_t for p in pending), np.float64, n),
                np.fromiter((s.phase for s in supervised), np.int64, n),
                np.fromiter((s.confidence for s in supervised), np.float64, n),
                np.fromiter((s.fault is not None for s in supervised), np.bool_, n),
                np.fromiter((s.changed for s in supervised), np.bool_, n),
                np.fromiter((p.speed_kmh for p in pending), np.float64, n),
                np.fromiter((p.accel_mps2 for p in pending), np.float64, n),
                np.fromiter((p.boom_dp_bar for p in pending), np.float64, n),
                np.fromiter((p.direction for p in pending), np.int64, n),
                np.fromiter(inputs_ok, np.bool_, n),
            )
            return list(zip(enable, power, strict=True))
        step = self.strategy.step
        out = []
        for p, ok, s in zip(pending, inputs_ok, supervised, strict=True):
            command = step(p.sample_t, s, p.speed_kmh, p.accel_mps2, p.boom_dp_bar, p.direction, ok)
            out.append((bool(command.enable), float(command.power_limit_kw)))
        return out

    def _node(
        self,
        prepared: PreparedTick,
        fault: FaultCode | None,
        inputs_ok: bool,
        supervised: SupervisedPhase,
        command: tuple[bool, float],
    ) -> _Acted:
        """The strategy's command made safe, and the J1939 node's part of the tick."""
        ood = prepared.ood
        if fault is None:
            fault = supervised.fault
        phase_value = Phase.UNKNOWN if ood else int(supervised.phase)  # never a phase while OOD
        # Phase unknown is the safe state: never regenerate in it, whatever the strategy says.
        enable, power_limit_kw = command
        regen = enable and inputs_ok and phase_value != Phase.UNKNOWN
        if prepared.bus_fault:
            regen = False
            fault = fault or FaultCode.BUS_FAULT
        network: list[tuple[int, bytes]] = []
        may_command = True
        address = None
        node = self.node
        if node is not None:
            address_lost = self._run_node(node, prepared, fault, ood, network)
            may_command = node.may_send_commands
            address = node.address
            if address_lost:
                regen = False  # no RegenEnable from a gateway without its address
                if fault is None or FAULT_DTCS.get(fault) is None:  # low_confidence, starting
                    fault = FaultCode.ADDRESS_LOST
        power = power_limit_kw if regen else 0.0
        return _Acted(supervised, fault, phase_value, regen, power, may_command, address, network)

    def _engine_requests(
        self, pending: Sequence[PreparedTick], acted: Sequence[_Acted]
    ) -> list[EngineRequest | None]:
        """TSC1's content over the ticks (None each: TSC1 is off)."""
        engine_request = self.engine_request
        if engine_request is None:
            return [None] * len(pending)
        kernel = self._engine_kernel
        if kernel is not None:
            n = len(pending)
            return list(
                kernel.run(
                    np.fromiter((p.sample_t for p in pending), np.float64, n),
                    np.fromiter((a.regen for a in acted), np.bool_, n),
                    np.fromiter((a.power for a in acted), np.float64, n),
                )
            )
        return [
            engine_request.step(p.sample_t, a.regen, a.power)
            for p, a in zip(pending, acted, strict=True)
        ]

    def _account(
        self,
        pending: Sequence[PreparedTick],
        acted: Sequence[_Acted],
        engines: Sequence[EngineRequest | None],
    ) -> list[tuple[float, float]]:
        """The energy account over the ticks: (cycle J, total J) after each."""
        if self._account_kernel is not None:
            return self._account_by_kernel(pending, acted, engines)
        account = self.regen_account
        out = []
        for p, a, engine in zip(pending, acted, engines, strict=True):
            account.update(
                p.sample_t,
                _LABELS[a.phase_value],
                a.regen,
                p.speed_kmh / 3.6 if p.valid else None,
                a.power * 1e3,
                engine.speed_rpm if engine is not None and engine.mode else None,
            )
            out.append((account.cycle_energy_j, account.total_energy_j))
        return out

    def _account_by_kernel(
        self,
        pending: Sequence[PreparedTick],
        acted: Sequence[_Acted],
        engines: Sequence[EngineRequest | None],
    ) -> list[tuple[float, float]]:
        kernel = self._account_kernel
        assert kernel is not None
        n = len(pending)
        t = np.empty(n)
        phase = np.empty(n, dtype=np.int64)
        regen = np.empty(n, dtype=np.bool_)
        speed = np.zeros(n)
        speed_given = np.empty(n, dtype=np.bool_)
        limit = np.empty(n)
        rpm = np.zeros(n)
        rpm_given = np.zeros(n, dtype=np.bool_)
        for i, (p, a, engine) in enumerate(zip(pending, acted, engines, strict=True)):
            t[i] = p.sample_t
            phase[i] = a.phase_value
            regen[i] = a.regen
            if p.valid:
                speed[i] = p.speed_kmh / 3.6
            speed_given[i] = p.valid
            limit[i] = a.power * 1e3
            if engine is not None and engine.mode:
                rpm[i] = engine.speed_rpm
                rpm_given[i] = True
        cycles, totals = kernel.run(
            t, phase, regen, speed, speed_given, limit, np.ones(n, np.bool_), rpm, rpm_given
        )
        return list(zip(cycles, totals, strict=True))

    def _decision_and_commands(
        self,
        prepared: PreparedTick,
        acted: _Acted,
        engine: EngineRequest | None,
        energy_j: tuple[float, float],
    ) -> TickResult:
        supervised = acted.supervised
        phase_value = acted.phase_value
        fault = acted.fault
        regen = acted.regen
        power = acted.power
        network = acted.network
        phase = _PHASES[phase_value]
        label = _LABELS[phase_value]
        confidence = float(supervised.confidence) if phase_value == supervised.phase else 0.0
        if not math.isfinite(confidence):
            confidence = 0.0
        fault_label = fault.label if fault else None
        ticks = self.counters.phase_ticks
        ticks[label] = ticks.get(label, 0) + 1
        if fault_label is not None:
            faults = self.counters.fault_ticks
            faults[fault_label] = faults.get(fault_label, 0) + 1
        cycle_j, total_j = energy_j
        # The frame carries the decision's value (rounded once), so the two always agree.
        recovered_kj = round(cycle_j / 1e3, 2)
        decision = Decision(
            supervised.t,  # the sample decided: sample_t less the supervisor's lag
            label,
            _LABELS[int(supervised.raw_phase)],
            round(confidence, 4),
            regen,
            fault_label,
            recovered_kj,
        )
        # Y cycles of the decisions as they come (core/cycles.py, as fleet counts them), the
        # energy so far from the account; an event when one completes, at this tick's time.
        cycle = self.cycles.step(decision.t, phase_value, total_j / 1e3)
        if cycle is not None:
            self._on_cycle(prepared.t, cycle)
        commands = self.commands
        address = acted.address
        if address is not None and address != commands.source_address:
            commands.set_source(address)  # commands follow the node to its new address
        if not acted.may_command:  # the claim does not stand: decided, not sent
            self.counters.commands_held += 1 if engine is None else 2
            return TickResult(decision, None, None, tuple(network))
        frame = commands.phase_command(
            prepared.t,
            phase,
            confidence,
            regen,
            power,
            int(fault) if fault is not None else int(FaultCode.NONE),
            recovered_kj,
        )
        engine_frame = commands.engine_request(prepared.t, engine) if engine is not None else None
        if network:
            return TickResult(decision, frame, engine_frame, tuple(network))
        return TickResult(decision, frame, engine_frame)

    def _on_cycle(self, t: float, cycle: Cycle) -> None:
        self.counters.y_cycles += 1
        detail: dict[str, object] = {
            "start_t": round(cycle.start_t, 3),
            "cycle_s": _rounded(cycle.cycle_s, 2),
            "loading_s": round(cycle.loading_s, 2),
            "loadings": cycle.loadings,
            "loaded_travel_s": round(cycle.loaded_travel_s, 2),
            "unloading_s": _rounded(cycle.unloading_s, 2),
            "energy_kj": _rounded(cycle.energy_kj, 2),
        }
        self.decide_events.append(Event(t, "y_cycle", detail))

    def _run_node(
        self,
        node: J1939Node,
        prepared: PreparedTick,
        fault: FaultCode | None,
        ood: bool,
        out: list[tuple[int, bytes]],
    ) -> bool:
        """The node's part of a tick at prepared.t: start (the first tick), the frames kept
        for it, the tick's faults (DM1), its timers; its frames go to `out`. True while the
        node does not hold its preferred address (FaultCode.ADDRESS_LOST)."""
        t = prepared.t
        sent = len(out)
        if not self._node_started:
            self._node_started = True
            out += node.start(t)
        # Everything at the tick's time: the frames the node sends in answer leave at this
        # tick (live and in a replay's TX log), so its 250 ms count from when they leave.
        for _, can_id, data in prepared.network:
            try:
                out += node.on_frame(t, can_id, data)
            except Exception as exc:  # one odd frame must never take the gateway down
                self.decide_events.append(
                    Event(t, "j1939_frame_error", {"error": f"{type(exc).__name__}: {exc}"})
                )
        faults = set()
        if fault is not None and fault is not FaultCode.ADDRESS_LOST and FAULT_DTCS.get(fault):
            faults.add(fault)
        if prepared.bus_fault:
            faults.add(FaultCode.BUS_FAULT)
        if ood:
            faults.add(FaultCode.OUT_OF_DISTRIBUTION)
        given = frozenset(faults)
        if given != self._node_faults:
            self._node_faults = given
            out += node.set_faults(t, given)
        out += node.poll(t)
        self.counters.network_out += len(out) - sent
        events = node.events()
        if events:
            kinds = self.counters.network_events
            for event in events:
                kinds[event.kind.value] = kinds.get(event.kind.value, 0) + 1
                self.decide_events.append(node_event(event))
        return FaultCode.ADDRESS_LOST in node.active_faults

    def _update_accel(self, speed_kmh: float) -> None:
        if self._speed_filtered is None:
            self._speed_filtered = speed_kmh
            self._accel = 0.0
            return
        previous = self._speed_filtered
        self._speed_filtered = previous + self._accel_alpha * (speed_kmh - previous)
        self._accel = (self._speed_filtered - previous) / 3.6 / self.period

    def safe_command(self) -> tuple[int, bytes] | None:
        """Phase unknown, RegenEnable 0: the last word before the gateway goes quiet; None
        when the J1939 node's claim does not stand (no command from an address not held)."""
        if self.node is not None and not self.node.may_send_commands:
            return None
        return self.commands.safe_command(self._now)

    def safe_engine_command(self) -> tuple[int, bytes] | None:
        """TSC1 override off: the engine's own governor again; None when TSC1 is off (or the
        node's claim does not stand)."""
        if self.engine_request is None:
            return None
        if self.node is not None and not self.node.may_send_commands:
            return None
        self.engine_request.reset()
        return self.commands.engine_request(self._now, OVERRIDE_OFF)

    def may_send(self, can_id: int) -> bool:
        """The gateway sends only its own DBC messages, with its own source address (while
        its J1939 node holds that address), and its node's frames (may_send_network)."""
        if self.commands.may_send(can_id):
            return self.node is None or self.node.may_send_commands
        return self.may_send_network(can_id)

    def may_send_network(self, can_id: int) -> bool:
        """A frame of the J1939 node: network management, identification, DM1/DM2, from the
        node's address or (Cannot Claim) the null address."""
        node = self.node
        if node is None or not 0 <= can_id < (1 << 29):
            return False
        pgn = e2e.pgn_of(can_id)
        source = can_id & 0xFF
        if pgn not in NODE_TX_PGNS:
            return False
        if source == NULL_ADDRESS:
            return pgn == Pgn.ADDRESS_CLAIMED
        return source == node.address

    def drain_events(self) -> list[Event]:
        """The events since the last call, by time. Those made in decide (the J1939 node's,
        stamped with their tick's time) and the others (mostly made in prepare, which in a
        replay batch runs ahead of decide) are queued apart and merged here, so both replay
        engines give the same order."""
        events, self.events = self.events, []
        if not self.decide_events:
            return events
        decide_events, self.decide_events = self.decide_events, []
        # decide's stages each take a batch in turn: by time again (stable: a tick's own
        # events keep their order)
        decide_events.sort(key=_event_time)
        return list(heapq.merge(events, decide_events, key=_event_time))


def _rounded(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)


def _event_time(event: Event) -> float:
    return event.t
