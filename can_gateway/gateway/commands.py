"""What the gateway sends: GW_PhaseCommand and TSC1 frames, built from a decision's values.

What belongs here (as opendbc's packer with its `create_*` builders): the
identifiers the gateway sends with, the frames it may send, the value sets of
each command (ranges, rounding, the constant TSC1 fields), its counters, and a
cache of whole frames (commands repeat a handful of value sets). Every frame
the gateway sends goes through `_encode`, the one call of the codec's encoder.
What does not: deciding what to send (the pipeline), sockets.
"""

from __future__ import annotations

from typing import Protocol

from can_gateway.config import Settings
from can_gateway.core import e2e
from can_gateway.core.contracts import Event, FrameCodec
from can_gateway.core.signals import COMMAND_MESSAGE, ENGINE_REQUEST_MESSAGE, Phase
from can_gateway.core.strategy import EngineRequest

CACHE_SIZE = 8192  # frames remembered (value sets x counters); cleared when full

CommandKey = tuple[int | bool | float | str, ...]


class SentCounter(Protocol):
    """Where the frames sent are counted (the pipeline's counters)."""

    frames_out: int


class CommandEncoder:
    """GW_PhaseCommand and TSC1 as frames: counter and CRC, cached; counted as sent."""

    def __init__(
        self,
        codec: FrameCodec,
        config: Settings,
        counters: SentCounter,
        events: list[Event],
    ) -> None:
        self.codec = codec
        self.counters = counters
        self.events = events
        source = config.gateway.source_address
        self.command_id = codec.frame_id(COMMAND_MESSAGE, source)
        self.engine_command_id: int | None = None
        if config.engine.tsc1:
            address = config.engine.address
            if config.mapping is not None and config.mapping.command.engine_address is not None:
                address = config.mapping.command.engine_address
            self.engine_command_id = e2e.with_destination(
                codec.frame_id(ENGINE_REQUEST_MESSAGE, source), address
            )
        self._own_ids = tuple(
            codec.frame_id(name, source)
            for name in codec.gateway_messages()
            if name != ENGINE_REQUEST_MESSAGE
        )
        self.allowed_tx_ids = self._allowed()
        self._counter = 0
        self._engine_counter = 0
        self._cache: dict[CommandKey, bytes] = {}

    @property
    def source_address(self) -> int:
        """The source address the commands go out from (the last byte of their identifiers)."""
        return self.command_id & 0xFF

    def set_source(self, address: int) -> None:
        """Send from `address` from now on (the J1939 node claimed another one): every
        identifier and what may be sent follow; the frame cache is cleared."""
        if address == self.source_address:
            return

        def moved(can_id: int) -> int:
            return (can_id & ~0xFF) | (address & 0xFF)

        self.command_id = moved(self.command_id)
        if self.engine_command_id is not None:
            self.engine_command_id = moved(self.engine_command_id)
        self._own_ids = tuple(moved(i) for i in self._own_ids)
        self.allowed_tx_ids = self._allowed()
        self._cache.clear()

    def _allowed(self) -> frozenset[int]:
        """What may be sent: the gateway's DBC messages, the command and TSC1 (when on)."""
        ids = {*self._own_ids, self.command_id}
        if self.engine_command_id is not None:
            ids.add(self.engine_command_id)
        return frozenset(ids)

    def may_send(self, can_id: int) -> bool:
        """The gateway sends only its own DBC messages, with its own source address."""
        return can_id in self.allowed_tx_ids

    def phase_command(
        self,
        t: float,
        phase: Phase,
        confidence: float,
        regen: bool,
        power_kw: float,
        fault_value: int,
        recovered_kj: float = 0.0,
    ) -> tuple[int, bytes] | None:
        """GW_PhaseCommand; None when it could not be encoded (an encode_error event at `t`)."""
        confidence_pct = min(100.0, max(0.0, round(confidence * 200.0) / 2.0))
        power = min(300.0, max(0.0, round(power_kw, 2)))
        energy_kj = min(250, max(0, round(recovered_kj)))
        # Commands repeat a handful of value sets: remember whole frames (counter included).
        key = (int(phase), regen, confidence_pct, power, fault_value, energy_kj, self._counter)
        data = self._cached(key)
        if data is None:  # values are built only for a frame not encoded before
            values = {
                "Phase": int(phase),
                "RegenEnable": 1 if regen else 0,
                "PhaseConfidence": confidence_pct,
                "RegenPowerLimit": power,
                "FaultCode": fault_value,
                "RecoveredEnergyCycle": energy_kj,
            }
            data = self._encode(t, COMMAND_MESSAGE, self.command_id, key, values, self._counter)
        if data is None:
            return None
        self._counter = (self._counter + 1) & 0x0F
        return self.command_id, data

    def safe_command(self, t: float) -> tuple[int, bytes]:
        """Phase unknown, RegenEnable 0: the last word before the gateway goes quiet."""
        frame = self.phase_command(t, Phase.UNKNOWN, 0.0, False, 0.0, 0)
        assert frame is not None  # constant, in-range values
        return frame

    def engine_request(self, t: float, request: EngineRequest) -> tuple[int, bytes] | None:
        """TSC1: override mode and requested speed, low priority, 20 ms rate (dbc/ comments)."""
        assert self.engine_command_id is not None
        speed = min(8031.875, max(0.0, round(request.speed_rpm * 8.0) / 8.0))
        key = (ENGINE_REQUEST_MESSAGE, int(request.mode), speed, self._engine_counter)
        can_id = self.engine_command_id
        data = self._cached(key)
        if data is None:
            values = {
                "EngOverrideCtrlMode": int(request.mode),
                "EngRqedSpeedCtrlConditions": 0,  # transient optimized, driveline disengaged
                "OverrideCtrlModePriority": 3,  # low: any other controller's request wins
                "EngRqedSpeed_SpeedLimit": speed,
                "TSC1TransmissionRate": 6,  # 20 ms
                "TSC1ControlPurpose": 31,  # temporary powertrain control
            }
            data = self._encode(
                t, ENGINE_REQUEST_MESSAGE, can_id, key, values, self._engine_counter
            )
        if data is None:
            return None
        self._engine_counter = (self._engine_counter + 1) % e2e.J1939_71_COUNTER_MODULO
        return can_id, data

    def _cached(self, key: CommandKey) -> bytes | None:
        """The frame encoded before for `key` (counted as sent), or None: then _encode."""
        data = self._cache.get(key)
        if data is not None:
            self.counters.frames_out += 1
        return data

    def _encode(
        self,
        t: float,
        name: str,
        can_id: int,
        key: CommandKey,
        values: dict[str, float],
        counter: int,
    ) -> bytes | None:
        """The one encoder of everything the gateway sends, for a frame not cached yet."""
        try:
            data = self.codec.encode(name, values, counter, can_id)
        except (ValueError, KeyError) as exc:
            self.events.append(Event(t, "encode_error", {"error": str(exc)}))
            return None
        if len(self._cache) >= CACHE_SIZE:
            self._cache.clear()
        self._cache[key] = data
        self.counters.frames_out += 1
        return data
