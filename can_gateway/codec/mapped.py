"""Integrator mapping: any CAN database in front of the gateway's canonical inputs.

The model, the input monitor, the features, the supervisor and the strategy
read five canonical inputs (core.signals.INPUT_SIGNALS, in bar, km/h and the
Direction enum) and write one canonical command (GW_PhaseCommand's signals).
An OEM bus carries them under its own names, units and scalings, in other
messages (J1939 CCVS1, proprietary pressures, a transmission message), with
or without the contract's counter and CRC. This module is the layer between:

  - `MappingSettings` ([mapping] in the service TOML, pydantic): per input a
    message + signal, unit, sign inversion, enum map (direction), an optional
    sign taken from another signal; per message the cycle time, timeout and
    which E2E checks apply; the command message and its signals.
  - `MappedCodec`: decodes the integrator's frames into `Decoded` values with
    canonical names and units (message names stay the integrator's, so the
    monitor keeps one E2E receiver per real message), and encodes the
    canonical command into the integrator's command layout.
  - `message_specs()`: the input monitor's specs for the mapped messages.

Without a [mapping] section the gateway runs the plain Codec exactly as
before; `default_mapping()` states the shipped dbc/wheel_loader.dbc layout
as a mapping (a test holds the two to the same decisions).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from can_gateway.core import e2e
from can_gateway.core.contracts import MessageLayout
from can_gateway.core.signals import (
    COMMAND_MESSAGE,
    ENGINE_REQUEST_MESSAGE,
    INPUT_SIGNALS,
    INPUT_UNITS,
    SAMPLE_PERIOD_S,
    Direction,
)

# --------------------------------------------------------------------------- units
# unit -> (quantity, factor to the quantity's SI unit). A small table on purpose:
# these are the units wheel-loader buses use; anything else is a clear error.
UNITS: dict[str, tuple[str, float]] = {
    "Pa": ("pressure", 1.0),
    "kPa": ("pressure", 1e3),
    "MPa": ("pressure", 1e6),
    "mbar": ("pressure", 1e2),
    "bar": ("pressure", 1e5),
    "psi": ("pressure", 6894.757293168361),
    "m/s": ("speed", 1.0),
    "km/h": ("speed", 1.0 / 3.6),
    "mph": ("speed", 0.44704),
    "%": ("ratio", 0.01),
    "kW": ("power", 1e3),
    "W": ("power", 1.0),
    "kJ": ("energy", 1e3),
    "J": ("energy", 1.0),
}
UNIT_ALIASES = {"kph": "km/h", "kmh": "km/h", "km/hr": "km/h", "kpa": "kPa", "mpa": "MPa"}


class UnitError(ValueError):
    """Two units that do not convert into each other, or a unit not in the table."""


def canonical_unit(unit: str) -> str:
    unit = unit.strip()
    return UNIT_ALIASES.get(unit, UNIT_ALIASES.get(unit.lower(), unit))


def unit_factor(from_unit: str, to_unit: str) -> float:
    """Multiply a value in `from_unit` by this to get it in `to_unit`."""
    a, b = canonical_unit(from_unit), canonical_unit(to_unit)
    if a == b:
        return 1.0
    if a not in UNITS:
        raise UnitError(f"unknown unit {from_unit!r} (known: {', '.join(UNITS)})")
    if b not in UNITS:
        raise UnitError(f"unknown unit {to_unit!r} (known: {', '.join(UNITS)})")
    (qa, fa), (qb, fb) = UNITS[a], UNITS[b]
    if qa != qb:
        raise UnitError(f"cannot convert {from_unit} ({qa}) to {to_unit} ({qb})")
    return fa / fb


# --------------------------------------------------------------------------- settings
class _Section(BaseModel):
    # The string under each key is its description (the docs' configuration reference).
    model_config = ConfigDict(extra="forbid", frozen=True)


DIRECTION_NAMES = {d.name.lower(): d for d in Direction} | {
    "not_available": Direction.NOT_AVAILABLE
}


class SignSource(_Section):
    """Take the sign of an unsigned input from another signal (CCVS1 has no direction)."""

    message: str
    """The message that carries the sign."""
    signal: str
    """The signal that carries the sign."""
    negative: tuple[float, ...]
    """Raw values of `signal` that mean "negative" (e.g. `[1]` for reverse)."""


class InputMapping(_Section):
    message: str
    """The message of your database that carries this input."""
    signal: str
    """The signal in that message."""
    unit: str | None = None
    """The signal's unit, converted to the model's (bar, km/h). Unset: the DBC's unit."""
    invert: bool = False
    """Multiply by -1 (a pressure measured the other way round)."""
    enum: dict[str, str] | None = None
    """DirectionSelector only: raw value -> `neutral`, `forward`, `reverse` or
    `not_available`, e.g. `{ "0" = "neutral", "1" = "reverse", "2" = "forward" }`."""
    sign_from: SignSource | None = None
    """Take the sign of an unsigned input from another signal (J1939 CCVS1 has no
    direction)."""

    @field_validator("enum")
    @classmethod
    def _enum_names(cls, value: dict[str, str] | None) -> dict[str, str] | None:
        if value is None:
            return value
        for raw, name in value.items():
            try:
                float(raw)
            except ValueError:
                raise ValueError(f"enum key {raw!r} is not a number") from None
            if name.lower() not in DIRECTION_NAMES:
                raise ValueError(f"enum value {name!r}: use one of {', '.join(DIRECTION_NAMES)}")
        return value


class MessageMapping(_Section):
    cycle_ms: float = Field(default=20.0, gt=0)
    """The message's cycle time; `check` refuses one slower than the 50 Hz sampling."""
    timeout_ms: float | None = Field(default=None, gt=0)
    """Inputs of the message are invalid this long after its last valid frame. Unset: 3
    cycles."""
    counter: bool | str = True
    """`true`: the contract's 4-bit counter (byte 6, bits 0-3); a name: that DBC signal;
    `false`: none (a running frame count takes its place)."""
    crc: bool = True
    """The contract's CRC-8/SAE-J1850 in byte 7."""
    required: bool = True
    """The inputs are invalid while this message is missing."""

    @property
    def timeout_s(self) -> float:
        return (self.timeout_ms if self.timeout_ms is not None else 3 * self.cycle_ms) / 1000.0


class CommandMapping(_Section):
    message: str = COMMAND_MESSAGE
    """The message the gateway sends its command in."""
    phase: str = "Phase"
    """The signal for the phase."""
    confidence: str | None = "PhaseConfidence"
    """The signal for the confidence in %; `""`: this bus has none."""
    regen: str = "RegenEnable"
    """The signal for the regeneration enable (0/1)."""
    power_limit: str | None = "RegenPowerLimit"
    """The signal for the regeneration power limit in kW; `""`: none."""
    fault: str | None = "FaultCode"
    """The signal for the fault code; `""`: none."""
    energy: str | None = "RecoveredEnergyCycle"
    """The signal for the energy recovered in the current Y cycle in kJ; `""`: none."""
    phase_values: dict[str, int] = Field(
        default_factory=lambda: {"travel": 0, "loading": 1, "unloading": 2, "unknown": 3}
    )
    """Raw values of the phase signal for travel, loading, unloading and unknown."""
    source_address: int | None = Field(default=None, ge=0, le=0xFF)
    """The command's J1939 source address. Unset: `gateway.source_address`."""
    counter: bool | str = True
    """`true`: the contract's counter; a name: that DBC signal; `false`: none."""
    crc: bool = True
    """The contract's CRC-8/SAE-J1850 in byte 7."""
    engine_address: int | None = Field(default=None, ge=0, le=0xFD)
    """The engine's J1939 address, where TSC1 goes. Unset: `engine.address` in the settings.
    TSC1 is the standard's message: its layout comes from the shipped DBC when the
    integrator's database has none."""

    @field_validator("confidence", "power_limit", "fault", "energy")
    @classmethod
    def _empty_is_none(cls, value: str | None) -> str | None:
        return value or None  # TOML has no null: "" means "this bus has no such signal"

    @field_validator("phase_values")
    @classmethod
    def _all_phases(cls, value: dict[str, int]) -> dict[str, int]:
        missing = {"travel", "loading", "unloading", "unknown"} - set(value)
        if missing:
            raise ValueError(f"phase_values lacks {', '.join(sorted(missing))}")
        return value


class MappingSettings(_Section):
    dbc: Path | None = None
    """Your CAN database (anything cantools loads: DBC, KCD, SYM, ARXML), relative to the
    TOML file. Unset: `gateway.dbc`."""
    base_dir: Path | None = None
    """Set by the loader to the TOML file's folder (relative paths start there); not
    written by hand."""
    inputs: dict[str, InputMapping]
    """Per canonical input (`[mapping.inputs.VehicleSpeed]`, ...): where it comes from."""
    messages: dict[str, MessageMapping] = Field(default_factory=dict)
    """Per input message of your database (`[mapping.messages.NAME]`): cycle, timeout, E2E."""
    command: CommandMapping = Field(default_factory=CommandMapping)
    """The command message and its signals in your database."""

    @model_validator(mode="after")
    def _every_input(self) -> MappingSettings:
        unknown = sorted(set(self.inputs) - set(INPUT_SIGNALS))
        if unknown:
            raise ValueError(f"unknown input {unknown[0]} (inputs: {', '.join(INPUT_SIGNALS)})")
        return self

    def resolve(self, path: Path | None) -> Path | None:
        if path is None or path.is_absolute() or self.base_dir is None:
            return path
        return self.base_dir / path

    def message_settings(self, name: str) -> MessageMapping:
        return self.messages.get(name, MessageMapping())

    def input_messages(self) -> tuple[str, ...]:
        """The messages that carry mapped inputs (or their signs), in first-use order."""
        names: list[str] = []
        for canonical in INPUT_SIGNALS:
            m = self.inputs.get(canonical)
            if m is None:
                continue
            for name in (m.message, m.sign_from.message if m.sign_from else None):
                if name is not None and name not in names:
                    names.append(name)
        return tuple(names)


def default_mapping() -> MappingSettings:
    """dbc/wheel_loader.dbc as a mapping: the layout the gateway reads without one."""
    inputs = {
        "BucketCylPressureDiff": InputMapping(
            message="WL_Hydraulics", signal="BucketCylPressureDiff"
        ),
        "VehicleSpeed": InputMapping(message="WL_Drive", signal="VehicleSpeed"),
        "DirectionSelector": InputMapping(
            message="WL_Drive",
            signal="DirectionSelector",
            enum={"0": "neutral", "1": "forward", "2": "reverse", "3": "not_available"},
        ),
        "DriveCircuitPressureDiff": InputMapping(
            message="WL_Drive", signal="DriveCircuitPressureDiff"
        ),
        "BoomCylPressureDiff": InputMapping(message="WL_Hydraulics", signal="BoomCylPressureDiff"),
    }
    messages = {"WL_Hydraulics": MessageMapping(), "WL_Drive": MessageMapping()}
    return MappingSettings(inputs=inputs, messages=messages)


# --------------------------------------------------------------------------- codec
class MappingError(ValueError):
    """The mapping does not fit the database; one line naming what."""


def _signal(message: Any, name: str, where: str) -> Any:
    for sig in message.signals:
        if sig.name == name:
            return sig
    raise MappingError(f"{where}: message {message.name} has no signal {name}")


class _Input:
    """How one canonical input is read from its integrator signal."""

    __slots__ = (
        "canonical",
        "signal",
        "minimum",
        "maximum",
        "factor",
        "enum",
        "sign_message",
        "sign_signal",
        "negative",
    )

    def __init__(self, canonical: str, mapping: InputMapping, message: Any) -> None:
        self.canonical = canonical
        sig = _signal(message, mapping.signal, f"inputs.{canonical}")
        self.signal = sig.name
        self.minimum = float(sig.minimum) if sig.minimum is not None else -math.inf
        self.maximum = float(sig.maximum) if sig.maximum is not None else math.inf
        self.enum: dict[float, float] | None = None
        self.factor = 1.0
        if canonical == "DirectionSelector":
            raw_map = mapping.enum or {str(d.value): d.name.lower() for d in Direction}
            self.enum = {
                float(raw): float(DIRECTION_NAMES[name.lower()].value)
                for raw, name in raw_map.items()
            }
        else:
            unit = mapping.unit if mapping.unit is not None else (sig.unit or "")
            try:
                self.factor = unit_factor(unit, INPUT_UNITS[canonical])
            except UnitError as exc:
                raise MappingError(f"inputs.{canonical}: {exc}") from None
        if mapping.invert:
            self.factor = -self.factor
        self.sign_message = mapping.sign_from.message if mapping.sign_from else None
        self.sign_signal = mapping.sign_from.signal if mapping.sign_from else None
        self.negative = frozenset(mapping.sign_from.negative) if mapping.sign_from else frozenset()


def _field(sig: Any) -> tuple[int, int, int, float, float] | None:
    """(start, mask, sign bit, scale, offset) of a little-endian integer signal, else None."""
    if sig.byte_order != "little_endian" or sig.is_float or sig.multiplexer_ids:
        return None
    sign_bit = (1 << (sig.length - 1)) if sig.is_signed else 0
    return sig.start, (1 << sig.length) - 1, sign_bit, sig.scale, sig.offset


class _Message:
    __slots__ = (
        "message",
        "name",
        "pgn",
        "settings",
        "inputs",
        "counter_signal",
        "alive",
        "signs",
        "fields",
    )

    def __init__(self, message: Any, settings: MessageMapping) -> None:
        self.message = message
        self.name = message.name
        self.pgn = e2e.pgn_of(message.frame_id) if message.is_extended_frame else None
        self.settings = settings
        self.inputs: list[_Input] = []
        self.counter_signal = settings.counter if isinstance(settings.counter, str) else None
        if self.counter_signal is not None:
            _signal(message, self.counter_signal, f"messages.{self.name}.counter")
        self.alive = 0  # stands in for a counter when the message has none
        self.signs: list[tuple[str, str]] = []  # (sign signal, canonical input) read from here
        # signal -> bit field, for the straight decode; None: cantools decodes this message
        self.fields: dict[str, tuple[int, int, int, float, float]] | None = None

    def compile(self) -> None:
        """Bit fields of the signals decode reads, when all are plain little-endian integers."""
        if self.message.is_multiplexed() or self.message.is_container:
            return
        wanted = [i.signal for i in self.inputs] + [name for name, _ in self.signs]
        if self.counter_signal is not None:
            wanted.append(self.counter_signal)
        fields = {}
        for name in wanted:
            field = _field(self.message.get_signal_by_name(name))
            if field is None:
                return
            fields[name] = field
        self.fields = fields

    def read(self, data: bytes | bytearray) -> dict[str, float]:
        """The wanted signals' physical values (raw * scale + offset, as cantools computes them)."""
        assert self.fields is not None
        raw = int.from_bytes(data, "little")
        out = {}
        for name, (start, mask, sign_bit, scale, offset) in self.fields.items():
            v = (raw >> start) & mask
            if sign_bit and v & sign_bit:
                v -= sign_bit << 1
            out[name] = v * scale + offset
        return out


class MappedCodec:
    """Codec-compatible decode/encode through a MappingSettings (see module docstring).

    `decode` never raises. A message without a counter gets a running frame
    count as its counter, so the monitor's sequence check always passes for it:
    only the timeout (and the CRC, when configured) protects such a message.
    """

    def __init__(self, mapping: MappingSettings, dbc_path: str | Path | None = None) -> None:
        import cantools
        from cantools.database.can import Database

        from can_gateway.core.contracts import Decoded, Rejected, RejectReason
        from can_gateway.paths import default_dbc

        self._result_types = (Decoded, Rejected, RejectReason)  # adapters import cantools: lazily

        path = mapping.resolve(mapping.dbc) or (Path(dbc_path) if dbc_path else default_dbc())
        try:
            db = cantools.database.load_file(str(path))
        except Exception as exc:  # cantools raises many types for a bad file
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise MappingError(f"cannot load database {path}: {first}") from None
        if not isinstance(db, Database):
            raise MappingError(f"{path} is not a CAN database")
        self.mapping = mapping
        self.path = path
        self.db = db
        self._by_name = {m.name: m for m in db.messages}
        self._rx: dict[str, _Message] = {}
        for name in mapping.input_messages():
            self._rx[name] = _Message(self._lookup(name, "inputs"), mapping.message_settings(name))
        for canonical in INPUT_SIGNALS:
            m = mapping.inputs.get(canonical)
            if m is None:
                raise MappingError(f"inputs.{canonical}: not mapped (every model input needs one)")
            rx = self._rx[m.message]
            rx.inputs.append(_Input(canonical, m, rx.message))
            if m.sign_from is not None:
                sign_rx = self._rx[m.sign_from.message]
                _signal(sign_rx.message, m.sign_from.signal, f"inputs.{canonical}.sign_from")
                sign_rx.signs.append((m.sign_from.signal, canonical))
        for name in mapping.messages:
            if name not in self._rx:
                raise MappingError(f"messages.{name}: carries no mapped input")
        self._sign_state: dict[str, bool | None] = dict.fromkeys(INPUT_SIGNALS)
        for rx in self._rx.values():
            rx.compile()
        self._by_pgn = {rx.pgn: rx for rx in self._rx.values() if rx.pgn is not None}
        self._by_std_id = {rx.message.frame_id: rx for rx in self._rx.values() if rx.pgn is None}
        cmd = mapping.command
        self.command = self._lookup(cmd.message, "command")
        self._command_signals: dict[str, str | None] = {
            "Phase": cmd.phase,
            "PhaseConfidence": cmd.confidence,
            "RegenEnable": cmd.regen,
            "RegenPowerLimit": cmd.power_limit,
            "FaultCode": cmd.fault,
            "RecoveredEnergyCycle": cmd.energy,
        }
        for canonical, signal_name in self._command_signals.items():
            if signal_name is not None:
                _signal(self.command, signal_name, f"command.{canonical}")
        self._phase_raw = {
            v: cmd.phase_values[p.label] for v, p in ((int(p), p) for p in _phases())
        }
        self._confidence_factor = 1.0
        if cmd.confidence is not None:
            unit = _signal(self.command, cmd.confidence, "command").unit or "%"
            try:
                self._confidence_factor = unit_factor("%", unit)
            except UnitError as exc:
                raise MappingError(f"command.confidence: {exc}") from None
        if cmd.crc and self.command.length != 8:
            raise MappingError(
                f"command: the contract's CRC needs 8 bytes, {cmd.message} has {self.command.length}"
            )
        self.machine_messages = tuple(self._rx)
        self.command_message = cmd.message
        self._shipped: Any = None  # the shipped Codec, for TSC1 when this database has none

    def _lookup(self, name: str, where: str) -> Any:
        try:
            return self._by_name[name]
        except KeyError:
            raise MappingError(f"{where}: {self.path.name} has no message {name}") from None

    # -- what the pipeline asks a codec (core/contracts.FrameCodec) ----------
    def layout(self, name: str) -> MessageLayout | None:
        return None  # an integrator's layout is decoded frame by frame

    def check_inputs(self, signals: Sequence[str]) -> None:
        missing = [name for name in signals if name not in self.mapping.inputs]
        if missing:  # __init__ refused such a mapping already
            raise ValueError(f"mapping: inputs {missing} are not mapped")

    def gateway_messages(self) -> tuple[str, ...]:
        from can_gateway.codec.dbc import gateway_messages

        return gateway_messages(self.db)

    def message(self, name: str) -> Any:
        if name == COMMAND_MESSAGE:
            return self.command
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"message {name!r} is not in {self.path}") from None

    def _standard(self, name: str) -> Any:
        """A J1939 standard message the integrator's database lacks (TSC1): the shipped codec's."""
        if name in self._by_name or name != ENGINE_REQUEST_MESSAGE:
            return None
        if self._shipped is None:
            from can_gateway.codec.dbc import Codec

            self._shipped = Codec()
        return self._shipped

    def frame_id(self, name: str, source_address: int | None = None) -> int:
        # The gateway's own address on this bus (command.source_address) is TSC1's too.
        command = name in (COMMAND_MESSAGE, self.command_message, ENGINE_REQUEST_MESSAGE)
        shipped = self._standard(name)
        if shipped is not None:
            if self.mapping.command.source_address is not None:
                source_address = self.mapping.command.source_address
            return int(shipped.frame_id(name, source_address))
        frame_id = int(self.message(name).frame_id)
        if command and self.mapping.command.source_address is not None:
            source_address = self.mapping.command.source_address
        if source_address is not None and self.message(name).is_extended_frame:
            frame_id = (frame_id & ~0xFF) | (source_address & 0xFF)
        return frame_id

    def message_specs(self) -> dict[str, Any]:
        """The input monitor's specs: canonical plausibility limits, the mapping's cycles and timeouts."""
        from can_gateway.core.plausibility import MessageSpec, default_message_specs

        limits: dict[str, Any] = {}
        for spec in default_message_specs().values():
            limits.update(spec.signals)
        specs = {}
        for name, rx in self._rx.items():
            specs[name] = MessageSpec(
                {i.canonical: limits[i.canonical] for i in rx.inputs},
                cycle_s=rx.settings.cycle_ms / 1000.0,
                required=rx.settings.required,
                timeout_s=rx.settings.timeout_s,
            )
        return specs

    # -- decode ---------------------------------------------------------------
    def decode(
        self,
        can_id: int,
        data: bytes | bytearray,
        *,
        is_extended: bool = True,
        is_remote: bool = False,
        is_error: bool = False,
    ) -> Any:
        Decoded, Rejected, RejectReason = self._result_types

        if is_error:
            return Rejected(RejectReason.ERROR_FRAME)
        rx = self._by_pgn.get(e2e.pgn_of(can_id)) if is_extended else self._by_std_id.get(can_id)
        if rx is None:
            if not is_extended:
                return Rejected(RejectReason.NOT_EXTENDED)
            return Rejected(RejectReason.UNKNOWN_ID, detail=f"{can_id:#x}")
        name = rx.name
        if is_remote:
            return Rejected(RejectReason.REMOTE_FRAME, name)
        if len(data) != rx.message.length:
            return Rejected(RejectReason.WRONG_LENGTH, name, f"{len(data)} bytes")
        settings = rx.settings
        if settings.crc and rx.pgn is not None and not e2e.checksum_ok(rx.pgn, data):
            return Rejected(RejectReason.BAD_CRC, name)
        raw: Any
        if rx.fields is not None:
            raw = rx.read(data)
        else:
            try:
                raw = rx.message.decode(
                    bytes(data), decode_choices=False, scaling=True, allow_truncated=False
                )
            except Exception as exc:  # cantools raises several types; all mean "undecodable"
                return Rejected(RejectReason.DECODE_ERROR, name, str(exc).splitlines()[0][:80])
            if not isinstance(raw, dict):
                return Rejected(RejectReason.DECODE_ERROR, name, "container message")
        for sign_signal, canonical in rx.signs:
            value = raw.get(sign_signal)
            self._sign_state[canonical] = (
                None
                if value is None
                else float(value)
                in (
                    self.mapping.inputs[canonical].sign_from.negative  # type: ignore[union-attr]
                )
            )
        values: dict[str, float] = {}
        for item in rx.inputs:
            value = float(raw[item.signal])
            if not math.isfinite(value):
                return Rejected(RejectReason.NOT_FINITE, name, item.signal)
            if not item.minimum <= value <= item.maximum:
                return Rejected(RejectReason.OUT_OF_RANGE, name, f"{item.signal}={value}")
            if item.enum is not None:
                value = item.enum.get(value, float(Direction.NOT_AVAILABLE))
            else:
                value = value * item.factor
            if item.sign_message is not None:
                negative = self._sign_state[item.canonical]
                if negative is None:  # no sign seen yet: the value is not usable
                    return Rejected(RejectReason.OUT_OF_RANGE, name, f"{item.signal}: no sign yet")
                if negative:
                    value = -value
            values[item.canonical] = value
        if settings.counter is False:
            counter = rx.alive
            rx.alive = (rx.alive + 1) & 0x0F
        elif rx.counter_signal is not None:
            counter = int(raw[rx.counter_signal]) & 0x0F
        else:
            counter = e2e.read_counter(data)
        source = can_id & 0xFF if is_extended else 0xFE
        return Decoded(name, values, counter, source)

    # -- encode ---------------------------------------------------------------
    def encode_inputs(self, name: str, values: dict[str, float], counter: int) -> bytes:
        """The inverse of `decode` for one input message: canonical values -> the integrator's frame.

        What the simulator uses to write a log in the integrator's layout. Values are
        clipped to the integrator signal's range; signals the mapping does not use get
        0 (or their minimum), unused bits are 1 (J1939 "not available").
        """
        rx = self._rx[name]
        message = rx.message
        data = {sig.name: _neutral(sig) for sig in message.signals}
        for sign_signal, canonical in rx.signs:
            source = self.mapping.inputs[canonical].sign_from
            assert source is not None
            negative = values[canonical] < 0
            data[sign_signal] = source.negative[0] if negative else _positive(source.negative)
        for item in rx.inputs:
            value = float(values[item.canonical])
            if item.enum is not None:
                inverse = {v: k for k, v in item.enum.items()}
                value = inverse.get(value, inverse.get(float(Direction.NOT_AVAILABLE), 0.0))
            else:
                if item.sign_message is not None:
                    value = abs(value)
                value = value / item.factor
            sig = message.get_signal_by_name(item.signal)
            low = sig.minimum if sig.minimum is not None else -math.inf
            high = sig.maximum if sig.maximum is not None else math.inf
            data[item.signal] = min(high, max(low, value))
        if rx.counter_signal is not None:
            data[rx.counter_signal] = counter
        payload = bytearray(message.encode(data, scaling=True, padding=True, strict=True))
        if rx.settings.counter is True:
            payload[e2e.COUNTER_BYTE] = (payload[e2e.COUNTER_BYTE] & 0xF0) | counter
        if rx.settings.crc and rx.pgn is not None:
            payload[e2e.CHECKSUM_BYTE] = e2e.frame_checksum(rx.pgn, payload)
        return bytes(payload)

    def encode(
        self, name: str, values: dict[str, float], counter: int, frame_id: int | None = None
    ) -> bytes:
        """Canonical command values (GW_PhaseCommand names) -> the integrator's command frame.

        TSC1 (the engine speed request) is the J1939 standard's layout: the
        integrator's DBC definition when it has one, else the shipped one.
        """
        if name == ENGINE_REQUEST_MESSAGE:
            shipped = self._standard(name)
            if shipped is not None:
                return bytes(shipped.encode(name, values, counter, frame_id))
            from can_gateway.codec.dbc import Codec

            return Codec.encode_message(self._by_name[name], values, counter, frame_id)
        if name not in (COMMAND_MESSAGE, self.command_message):
            raise KeyError(f"{name}: the mapped codec encodes only the command")
        cmd = self.mapping.command
        message = self.command
        data: dict[str, float] = {}
        for sig in message.signals:
            data[sig.name] = _neutral(sig)
        for canonical, signal_name in self._command_signals.items():
            if signal_name is None or canonical not in values:
                continue
            value = float(values[canonical])
            if canonical == "Phase":
                value = self._phase_raw[int(value)]
            elif canonical == "PhaseConfidence":
                value = value * self._confidence_factor
            data[signal_name] = value
        if isinstance(cmd.counter, str):
            data[cmd.counter] = counter
        from can_gateway.codec.dbc import encode_strict

        payload = bytearray(encode_strict(message, data))
        if cmd.crc or cmd.counter is True:
            pgn = e2e.pgn_of(message.frame_id)
            if cmd.crc:
                return e2e.protect(pgn, payload, counter)
            payload[e2e.COUNTER_BYTE] = (payload[e2e.COUNTER_BYTE] & 0xF0) | counter
        return bytes(payload)


def _phases() -> tuple[Any, ...]:
    from can_gateway.core.signals import Phase

    return tuple(Phase)


def _positive(negative: tuple[float, ...]) -> float:
    """The smallest non-negative raw value that does not mean "negative"."""
    value = 0.0
    while value in negative:
        value += 1.0
    return value


def _neutral(sig: Any) -> float:
    """A value every signal accepts: 0 if in range, else its minimum."""
    low = sig.minimum if sig.minimum is not None else 0.0
    high = sig.maximum if sig.maximum is not None else 0.0
    return 0.0 if low <= 0.0 <= high else float(low)


def samples_fit(cycle_ms: float) -> bool:
    """A message cycle that gives a fresh value at every 50 Hz sample."""
    return cycle_ms <= SAMPLE_PERIOD_S * 1000.0 + 1e-9
