"""Service configuration: defaults < TOML file < CAN_GATEWAY_* environment variables.

Nested keys are spelled with a double underscore in the environment, e.g.
`CAN_GATEWAY_BUS__CHANNEL=can1` or `CAN_GATEWAY_MODEL__THREADS=2`. Any wrong
setting ends in one `ConfigError` line that names the key, never a traceback.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from can_gateway.codec.mapped import MappingSettings

if TYPE_CHECKING:
    from can_gateway.core.j1939 import Name, NodeConfig

ENV_PREFIX = "CAN_GATEWAY_"
# Variables of the prefix that are not settings: the config file's path, the native
# build's switch (setup.py), the native test's and the benchmarks' directories, replay's
# kernels (replay/jit.py).
NOT_SETTINGS_ENV: Final = frozenset(
    ENV_PREFIX + name for name in ("CONFIG", "NATIVE", "NATIVE_DIR", "BENCH_DIR", "KERNELS")
)


class ConfigError(ValueError):
    """A setting is wrong; the message is one line that names the key."""


class _Section(BaseModel):
    # The string under each setting is its description: tools/docs_reference.py reads it
    # from the source for the docs' configuration reference (not at import: the service
    # would pay for it on every start), and a test requires one for every key.
    model_config = ConfigDict(extra="forbid", frozen=True)


class BusSettings(_Section):
    interface: str = "socketcan"
    """python-can interface by name: `socketcan` on the edge box; `virtual` and `udp_multicast`
    for tests and the demo; `pcan`, `kvaser`, ... for vendor adapters."""
    channel: str = "can0"
    """The CAN channel (on SocketCAN the network interface, brought up by systemd-networkd)."""
    bitrate: int | None = Field(default=None, gt=0)
    """Bit rate in bit/s for interfaces that set it themselves (PCAN, Kvaser, ...). Leave unset
    on SocketCAN: the network configuration owns the bit rate there."""
    options: dict[str, Any] = Field(default_factory=dict)
    """Extra keyword arguments handed to `can.Bus` as they are, for vendor interfaces
    (e.g. `fd = false`). Only settable in the TOML file."""
    source_addresses: tuple[int, ...] = ()
    """Accept machine frames only from these J1939 source addresses (the last byte of the
    29-bit identifier), e.g. `[0x00, 0x03]`. Empty: from any address."""
    receive_queue_size: int = Field(default=1024, ge=8)
    """Frames buffered between the bus reader and the pipeline; when it is full the oldest
    are dropped and counted, the reader never blocks."""
    reconnect_initial_s: float = Field(default=0.1, gt=0)
    """A bus that went away (adapter unplugged, interface down) is reopened after this
    delay, doubling up to `reconnect_max_s`."""
    reconnect_max_s: float = Field(default=5.0, gt=0)
    """The longest delay between two attempts to reopen the bus."""
    send_retries: int = Field(default=3, ge=0)
    """A command the driver refused (TX queue full) is retried this many times, then dropped
    and counted."""
    send_retry_delay_s: float = Field(default=0.002, ge=0)
    """The pause between two send retries."""

    @field_validator("source_addresses")
    @classmethod
    def _addresses_are_bytes(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        for address in value:
            if not 0 <= address <= 0xFF:
                raise ValueError(f"source address {address} is outside 0..255")
        return value


class ModelSettings(_Section):
    path: Path | None = None
    """The ONNX model; its `.onnx.json` sidecar must sit beside it and match it, or the
    service refuses to start. Unset: the shipped default model."""
    threads: int = Field(default=1, ge=1, le=64)
    """ONNX Runtime intra-op threads. 1 keeps latency even and leaves the other cores to the
    machine's own software."""
    backend: Literal["onnx", "torchscript"] = "onnx"
    """`onnx` (ONNX Runtime, the only backend the service needs) or `torchscript` (runs
    `NAME.pt` beside the `.onnx`; needs the train extra; for comparing the two exports)."""


class GatewaySettings(_Section):
    dbc: Path | None = None
    """The DBC that describes the bus. Unset: the shipped `dbc/wheel_loader.dbc`."""
    source_address: int = Field(default=0x80, ge=0, le=0xFF)
    """J1939 source address the gateway sends `GW_PhaseCommand` from (0x80 = 128)."""
    tick_period_s: float = Field(default=0.02, gt=0.001, le=1.0)
    """One decision and one command every tick: 0.02 s is the machine's 50 Hz."""
    input_timeout_s: float = Field(default=0.06, gt=0)
    """An input message missing for this long makes the inputs invalid: Phase unknown,
    RegenEnable 0 until they come back (3 cycles of 20 ms)."""
    recovery_samples: int = Field(default=3, ge=1)
    """Valid samples in a row needed after an input fault before the inputs count as valid
    again."""
    max_gap_s: float = Field(default=5.0, gt=0)
    """A gap between frames (or a clock step) longer than this re-anchors the 50 Hz tick grid
    instead of ticking through it."""
    settle_s: float = Field(default=0.004, ge=0, lt=0.02)
    """Live: how long after a tick is due the gateway waits for frames stamped before it
    (driver and kernel latency). Must stay below the tick period."""
    stall_s: float = Field(default=1.0, gt=0)
    """No decision for this long counts as a stalled pipeline: the `WATCHDOG=1` pings to
    systemd stop, and systemd restarts the service."""


def _j1939_text(value: str) -> str:
    if not value.isascii() or "*" in value:
        raise ValueError("must be ASCII without '*' (the field delimiter of the identification)")
    return value


class J1939Settings(_Section):
    """The gateway as a J1939 node ([j1939] in the TOML; core/j1939.py): its 64-bit NAME, the
    address it claims and where it may move, DM1 and the ECU identification it answers with.

    The NAME defaults are placeholders (except the industry group): set the manufacturer
    code SAE assigned to you and an identity number unique to each unit. With `enabled`
    (the default) the pipeline owns the node: it claims its address before any command.
    """

    enabled: bool = True
    """Run the gateway as a J1939 node (gateway/pipeline.py): Address Claimed first, no
    GW_PhaseCommand or TSC1 until the claim stands (250 ms), answers to Requests, DM1 of the
    gateway's faults; on losing the address to a lower NAME no commands from it.
    `false`: no claim, no answers, no DM1; commands from the first tick (a bench or a bus
    where another node claims for the gateway)."""

    identity_number: int = Field(default=0, ge=0, le=(1 << 21) - 1)
    """NAME identity number (21 bits, 0..2097151): unique per unit of one manufacturer,
    commonly the serial number."""
    manufacturer_code: int = Field(default=0, ge=0, le=(1 << 11) - 1)
    """NAME manufacturer code (11 bits, 0..2047), as assigned by SAE."""
    ecu_instance: int = Field(default=0, ge=0, le=7)
    """NAME ECU instance (3 bits): which of several ECUs of one function this is."""
    function_instance: int = Field(default=0, ge=0, le=31)
    """NAME function instance (5 bits)."""
    function: int = Field(default=30, ge=0, le=255)
    """NAME function (8 bits): 30 management computer (0..127 mean the same in every
    industry group, 128..253 depend on industry group and vehicle system)."""
    vehicle_system: int = Field(default=0, ge=0, le=127)
    """NAME vehicle system (7 bits): 0 non-specific."""
    vehicle_system_instance: int = Field(default=0, ge=0, le=15)
    """NAME vehicle system instance (4 bits)."""
    industry_group: int = Field(default=2, ge=0, le=7)
    """NAME industry group (3 bits): 2 construction."""
    arbitrary_address_capable: bool = True
    """NAME bit 64: on losing its address to a lower NAME the gateway claims a free address
    of `address_range`; `false`: it sends Cannot Claim Address and stops commanding."""
    preferred_address: int | None = Field(default=None, ge=0, le=253)
    """The address claimed at start (0..253). Unset: the mapping's `command.source_address`,
    else `gateway.source_address` (0x80), the address the commands are sent from: one
    address, set in one place."""
    address_range: tuple[int, int] = (128, 247)
    """`[min, max]` of the addresses the gateway may move to after losing its preferred
    one (default: J1939's self-configurable range 128..247)."""
    dm1: bool = True
    """Broadcast DM1 (active diagnostic trouble codes) once a second and at once on a
    change, once the address claim stands. Requests for DM1 and DM2 are answered anyway."""
    ecu_part_number: str = ""
    """ECU Identification (PGN 64965): part number (ASCII, no `*`)."""
    ecu_serial_number: str = ""
    """ECU Identification: serial number (ASCII, no `*`)."""
    ecu_location: str = ""
    """ECU Identification: where the ECU sits on the machine (ASCII, no `*`)."""
    ecu_type: str = "can-gateway"
    """ECU Identification: type (ASCII, no `*`)."""
    ecu_manufacturer: str = ""
    """ECU Identification: manufacturer name (ASCII, no `*`)."""

    @field_validator("address_range")
    @classmethod
    def _range_ok(cls, value: tuple[int, int]) -> tuple[int, int]:
        low, high = value
        for address in value:
            if not 0 <= address <= 253:
                raise ValueError(f"address {address} is outside the claimable 0..253")
        if low > high:
            raise ValueError(f"minimum {low} is above maximum {high}")
        return value

    @field_validator(
        "ecu_part_number", "ecu_serial_number", "ecu_location", "ecu_type", "ecu_manufacturer"
    )
    @classmethod
    def _text_ok(cls, value: str) -> str:
        return _j1939_text(value)

    def to_name(self) -> Name:
        """The 64-bit NAME these settings describe (the NAME's fields are settings of the
        same names; the reserved bit stays 0)."""
        from can_gateway.core.j1939 import NAME_LAYOUT, Name

        return Name(**{key: getattr(self, key) for key, _, _ in NAME_LAYOUT if key != "reserved"})


class EngineSettings(_Section):
    """The engine-pump shaft and the TSC1 engine speed request ([engine] in the TOML).

    Defaults: a ~10 t loader's 4.5 l engine (core.energy.ShaftParams). With
    `tsc1 = false` the gateway sends no TSC1 at all, only GW_PhaseCommand
    (RegenEnable); the recovered-energy estimate then keeps the working speed.
    """

    tsc1: bool = True
    """Send TSC1 (PGN 0) to the engine. `false`: only GW_PhaseCommand (RegenEnable) is sent."""
    address: int = Field(default=0x00, ge=0, le=0xFD)
    """The engine's J1939 address, the destination of TSC1 (0x00: engine #1)."""
    working_speed_rpm: float = Field(default=1800.0, ge=500.0, le=3000.0)
    """The engine's working speed: the shaft store is empty here, and TSC1 never asks below it."""
    max_speed_rpm: float = Field(default=2300.0, ge=500.0, le=3000.0)
    """The highest speed TSC1 may request while storing braking energy in the shaft."""
    inertia_kgm2: float = Field(default=1.5, gt=0.0, le=20.0)
    """Rotational inertia of engine, flywheel and pumps together (datasheet-class value for a
    ~10 t loader's 4.5 l engine; check it against the real engine's installation data)."""
    aux_power_kw: float = Field(default=6.0, ge=0.0, le=100.0)
    """Auxiliary loads on the shaft (cooling fan, charge and steering pumps), a sink at every
    moment."""

    @model_validator(mode="after")
    def _range(self) -> EngineSettings:
        if self.max_speed_rpm < self.working_speed_rpm:
            raise ValueError(
                f"max_speed_rpm {self.max_speed_rpm} is below working_speed_rpm {self.working_speed_rpm}"
            )
        return self


class StrategySettings(_Section):
    """When the drive may regenerate ([strategy] in the TOML; core/strategy.py)."""

    scope: Literal["travel_braking", "loaded_forward"] = "travel_braking"
    """Where RegenEnable may be on. `travel_braking` (the paper's way, with the engine-pump
    shaft as the store): any confirmed braking in travel, forward or reverse, loaded or empty.
    `loaded_forward` (the first strategy's): forward, loaded travel after a loading only, for
    a drive whose supplier has not cleared regeneration in reverse or with an empty bucket.
    Both need a known, confident, unchanged travel phase, a selected direction, speed above
    standing and a deceleration."""


class MetricsSettings(_Section):
    enabled: bool = False
    """Serve Prometheus metrics over HTTP (needs the `metrics` extra and, under systemd, the
    `metrics.conf` drop-in that allows IP sockets)."""
    address: str = "127.0.0.1"
    """The address the metrics endpoint listens on."""
    port: int = Field(default=9108, ge=1, le=65535)
    """The TCP port of the metrics endpoint."""


class LogSettings(_Section):
    level: Literal["debug", "info", "warning", "error"] = "info"
    """The lowest level logged."""
    format: Literal["auto", "console", "json"] = "auto"
    """`auto`: readable console lines on a terminal, JSON lines otherwise (under systemd,
    stderr is the journal); `console` or `json` force one."""


class SignalCalibration(_Section):
    """value seen by the model = gain * value on the bus + offset (offset in the signal's unit)."""

    gain: float = Field(default=1.0, ge=0.1, le=10.0)
    """Multiplies the value on the bus."""
    offset: float = Field(default=0.0, ge=-200.0, le=200.0)
    """Added after the gain, in the signal's unit (bar, km/h)."""


class CalibrationSettings(_Section):
    """Per-machine calibration (`can-gateway calibrate` writes it): maps this machine's readings
    onto the scales the model was trained on, before the features and the input-envelope guard."""

    model: str | None = None
    """The model the calibration was made for (a mismatch is reported, not refused)."""
    source: str | None = None
    """The log it was made from (informational)."""
    BucketCylPressureDiff: SignalCalibration | None = None
    """Gain and offset of the bucket cylinder pressure difference. Unset: as on the bus."""
    DriveCircuitPressureDiff: SignalCalibration | None = None
    """Gain and offset of the drive circuit pressure difference. Unset: as on the bus."""
    BoomCylPressureDiff: SignalCalibration | None = None
    """Gain and offset of the boom cylinder pressure difference. Unset: as on the bus."""
    VehicleSpeed: SignalCalibration | None = None
    """A speed correction. km/h is universal, so this is a sensor fix, never made by
    `calibrate`. (DirectionSelector is an enum and is never calibrated.)"""

    @model_validator(mode="before")
    @classmethod
    def _no_selector(cls, data: Any) -> Any:
        if isinstance(data, dict) and "DirectionSelector" in data:
            raise ValueError("DirectionSelector is an enum (F/N/R) and is never calibrated")
        return data

    def pairs(self) -> dict[str, tuple[float, float]]:
        """(gain, offset) of each calibrated signal."""
        out = {}
        for name in (
            "BucketCylPressureDiff",
            "DriveCircuitPressureDiff",
            "BoomCylPressureDiff",
            "VehicleSpeed",
        ):
            cal = getattr(self, name)
            if cal is not None:
                out[name] = (cal.gain, cal.offset)
        return out


class Settings(_Section):
    bus: BusSettings = Field(default_factory=BusSettings)
    """The CAN bus: interface, channel, receive filters, reconnects and send retries."""
    model: ModelSettings = Field(default_factory=ModelSettings)
    """The phase model and how it runs."""
    gateway: GatewaySettings = Field(default_factory=GatewaySettings)
    """The pipeline: DBC, own address, tick grid, timeouts and the watchdog."""
    engine: EngineSettings = Field(default_factory=EngineSettings)
    """The engine-pump shaft and the TSC1 engine speed request."""
    strategy: StrategySettings = Field(default_factory=StrategySettings)
    """The regeneration strategy's scope."""
    j1939: J1939Settings = Field(default_factory=J1939Settings)
    """The gateway as a J1939 node: NAME, address claim, DM1, identification."""
    metrics: MetricsSettings = Field(default_factory=MetricsSettings)
    """The optional Prometheus endpoint."""
    log: LogSettings = Field(default_factory=LogSettings)
    """Log level and format (structlog, on stderr)."""
    mapping: MappingSettings | None = None
    """Integrator mapping (`can_gateway/codec/mapped.py`), for a bus not laid out like the shipped
    DBC. Unset: the shipped layout with the plain codec."""
    calibration: CalibrationSettings | None = None
    """Per-machine signal calibration (`can-gateway calibrate` writes it). Unset: the model
    reads the bus values as they are."""

    @model_validator(mode="after")
    def _claimable_address(self) -> Settings:
        if self.j1939.preferred_address is None and self.j1939_address() > 253:
            key = (
                "gateway.source_address"
                if self.mapping is None or self.mapping.command.source_address is None
                else "mapping.command.source_address"
            )
            raise ValueError(
                f"{key} {self.j1939_address()} cannot be claimed "
                "(254 is the null address, 255 global): set j1939.preferred_address"
            )
        return self

    def j1939_address(self) -> int:
        """The address the gateway claims first: j1939.preferred_address, else the mapping's
        command.source_address, else gateway.source_address (the address its commands use)."""
        preferred = self.j1939.preferred_address
        if preferred is not None:
            return preferred
        if self.mapping is not None and self.mapping.command.source_address is not None:
            return int(self.mapping.command.source_address)
        return self.gateway.source_address


def j1939_node_config(settings: Settings, software_version: str) -> NodeConfig:
    """The J1939 node's configuration from the settings (`software_version`: what Software
    Identification answers, e.g. "can-gateway 0.1.0")."""
    from can_gateway.core.j1939 import EcuIdentification, NodeConfig

    j = settings.j1939
    return NodeConfig(
        name=j.to_name(),
        preferred_address=settings.j1939_address(),
        software_version=software_version,
        address_range=j.address_range,
        dm1=j.dm1,
        ecu=EcuIdentification(
            part_number=j.ecu_part_number,
            serial_number=j.ecu_serial_number,
            location=j.ecu_location,
            ecu_type=j.ecu_type,
            manufacturer=j.ecu_manufacturer,
        ),
    )


def _env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    """CAN_GATEWAY_SECTION__KEY=value -> {"section": {"key": value}} (values parsed by pydantic)."""
    tree: dict[str, Any] = {}
    for name, value in environ.items():
        if not name.startswith(ENV_PREFIX) or name in NOT_SETTINGS_ENV:
            continue
        path = name[len(ENV_PREFIX) :].lower().split("__")
        if len(path) != 2 or not all(path):
            raise ConfigError(
                f"{name}: expected {ENV_PREFIX}SECTION__KEY, e.g. {ENV_PREFIX}BUS__CHANNEL"
            )
        section, key = path
        if key in ("source_addresses", "address_range"):
            tree.setdefault(section, {})[key] = [int(v, 0) for v in value.replace(",", " ").split()]
        elif key == "options":
            raise ConfigError(f"{name}: bus options can only be set in the TOML file")
        else:
            tree.setdefault(section, {})[key] = value
    return tree


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _one_line(exc: ValidationError, source: str) -> str:
    err = exc.errors()[0]
    key = ".".join(str(p) for p in err["loc"]) or "(top level)"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown setting"
    return f"{source}: {key}: {msg}{more}"


def load_settings(
    path: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Settings:
    """Defaults, then the TOML file (or $CAN_GATEWAY_CONFIG), then the environment, then `overrides`."""
    env = os.environ if environ is None else environ
    if path is None and env.get(ENV_PREFIX + "CONFIG"):
        path = env[ENV_PREFIX + "CONFIG"]
    data: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        source = str(path)
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{path}: config file not found") from None
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read config file: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        env_tree = _env_overrides(env)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{ENV_PREFIX}BUS__SOURCE_ADDRESSES: {exc}") from None
    if env_tree:
        source = f"{source} + environment" if path is not None else "environment"
    data = _merge(_merge(data, env_tree), dict(overrides or {}))
    if path is not None and isinstance(data.get("mapping"), dict):
        data["mapping"].setdefault("base_dir", str(Path(path).resolve().parent))
    try:
        return Settings.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_one_line(exc, source)) from None
