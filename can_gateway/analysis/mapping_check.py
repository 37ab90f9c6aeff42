"""The mapping check: does this DBC + signal mapping fit the model? One finding per line.

Checks, without a bus: the database loads; every model input is mapped to a
message and signal that exist; units convert to the model's (sidecar) units;
the signal's range, converted, covers what the model was trained on (mean +-
3 std of its normalisation) and its resolution is fine enough; the direction
enum names forward, reverse and neutral; cycle times give a fresh value at
every 50 Hz sample and timeouts are sensible; the E2E bits (counter byte 6,
CRC byte 7) are free where they are enabled; the command message and its
signals exist and the phase values fit. Without a [mapping] section the
shipped layout's default mapping is checked.

What belongs here: `check_mapping` (settings and a model in, findings out) and
its helpers; `can-gateway check` (cli/check.py) prints the findings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from can_gateway.config import Settings

SAMPLE_MS = 20.0
MAX_TIMEOUT_MS = 200.0  # longer than this the gateway acts on values 10 samples old
RESOLUTION_OF_STD = 0.02  # a step coarser than 2 % of the training spread blurs the inputs
COVER_STD = 3.0


@dataclass(frozen=True)
class Finding:
    """One line of the check: ok, or a problem, and what it is about."""

    ok: bool
    text: str


def _bits(sig: Any) -> set[int]:
    """Bit positions (little-endian numbering, as in the contract) a signal occupies."""
    if sig.byte_order == "little_endian":
        return set(range(sig.start, sig.start + sig.length))
    # big-endian (Motorola): walk from the MSB
    bits, pos = set(), sig.start
    for _ in range(sig.length):
        bits.add(pos)
        pos = pos - 1 if pos % 8 else pos + 15
    return bits


def _signal(message: Any, name: str) -> Any | None:
    return next((s for s in message.signals if s.name == name), None)


def check_mapping(settings: Settings, model: str | Path | None = None) -> list[Finding]:
    """Every finding of `check`, in report order (problems have ok=False)."""
    import cantools
    from cantools.database.can import Database

    from can_gateway.codec.mapped import (
        DIRECTION_NAMES,
        MappedCodec,
        MappingError,
        UnitError,
        default_mapping,
        unit_factor,
    )
    from can_gateway.core.signals import INPUT_SIGNALS, INPUT_UNITS
    from can_gateway.model import ModelError, load_model_bundle
    from can_gateway.paths import default_dbc, default_model

    out: list[Finding] = []

    def ok(text: str) -> None:
        out.append(Finding(True, text))

    def problem(text: str) -> None:
        out.append(Finding(False, text))

    mapping = settings.mapping if settings.mapping is not None else default_mapping()
    dbc = mapping.resolve(mapping.dbc) or settings.gateway.dbc or default_dbc()
    model_path = Path(model) if model is not None else settings.model.path or default_model()
    spec = None
    units = dict(INPUT_UNITS)
    try:
        bundle = load_model_bundle(model_path)
        spec = bundle.spec
        units = dict(bundle.sidecar["inputs"]["units"])
        ok(f"model {bundle.onnx_path.name}: sidecar checks out, inputs {', '.join(spec.signals)}")
    except ModelError as exc:
        problem(f"model: {exc}")
    try:
        db = cantools.database.load_file(str(dbc))
        if not isinstance(db, Database):
            raise ValueError("not a CAN database")
    except Exception as exc:  # cantools raises many types for a bad file
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        problem(f"database {dbc}: cannot load: {first}")
        return out
    ok(f"database {Path(dbc).name}: {len(db.messages)} messages")
    messages = {m.name: m for m in db.messages}

    used_bits: dict[str, set[int]] = {}
    for canonical in INPUT_SIGNALS:
        entry = mapping.inputs.get(canonical)
        where = f"inputs.{canonical}"
        if entry is None:
            problem(f"{where}: not mapped (the model reads it)")
            continue
        message = messages.get(entry.message)
        if message is None:
            problem(f"{where}: {Path(dbc).name} has no message {entry.message}")
            continue
        sig = _signal(message, entry.signal)
        if sig is None:
            problem(f"{where}: message {entry.message} has no signal {entry.signal}")
            continue
        used_bits.setdefault(entry.message, set()).update(_bits(sig))
        low = sig.minimum if sig.minimum is not None else _raw_limit(sig, False)
        high = sig.maximum if sig.maximum is not None else _raw_limit(sig, True)
        if entry.sign_from is not None:
            sign_message = messages.get(entry.sign_from.message)
            if sign_message is None:
                problem(f"{where}.sign_from: no message {entry.sign_from.message}")
                continue
            sign_sig = _signal(sign_message, entry.sign_from.signal)
            if sign_sig is None:
                problem(
                    f"{where}.sign_from: message {entry.sign_from.message} has no signal "
                    f"{entry.sign_from.signal}"
                )
                continue
            used_bits.setdefault(entry.sign_from.message, set()).update(_bits(sign_sig))
            if low < 0:
                problem(f"{where}: sign_from on a signed signal ({entry.signal} goes to {low})")
            low, high = -high, high
        index = INPUT_SIGNALS.index(canonical)
        if canonical == "DirectionSelector":
            raw_map = entry.enum or {"0": "neutral", "1": "forward", "2": "reverse"}
            named = {DIRECTION_NAMES[v.lower()].name.lower() for v in raw_map.values()}
            missing = {"forward", "reverse", "neutral"} - named
            if missing:
                problem(f"{where}: enum maps no raw value to {', '.join(sorted(missing))}")
            outside = [k for k in raw_map if not low <= float(k) <= high]
            if outside:
                problem(f"{where}: enum values {', '.join(outside)} outside {entry.signal}'s range")
            if sig.scale != 1 or sig.offset != 0:
                problem(
                    f"{where}: {entry.signal} is scaled ({sig.scale}, {sig.offset}): not an enum"
                )
            if not missing and not outside:
                ok(f"{canonical} <- {entry.message}.{entry.signal}, enum {dict(raw_map)}")
            continue
        unit = entry.unit if entry.unit is not None else (sig.unit or "")
        if not unit:
            problem(f"{where}: {entry.signal} has no unit in the database; set {where}.unit")
            continue
        try:
            factor = unit_factor(unit, units.get(canonical, INPUT_UNITS[canonical]))
        except UnitError as exc:
            problem(f"{where}: {entry.message}.{entry.signal}: {exc}")
            continue
        if entry.invert:
            factor = -factor
        lo, hi = sorted((low * factor, high * factor))
        target = units.get(canonical, INPUT_UNITS[canonical])
        fine = True
        if spec is not None:
            mean = spec.normaliser.mean[index]
            std = spec.normaliser.std[index]
            need_lo, need_hi = mean - COVER_STD * std, mean + COVER_STD * std
            if lo > need_lo or hi < need_hi:
                problem(
                    f"{where}: range {lo:g}..{hi:g} {target} does not cover the model's "
                    f"{need_lo:.4g}..{need_hi:.4g} {target} (training mean +-{COVER_STD:g} std)"
                )
                fine = False
            step = abs(sig.scale * factor)
            if step > RESOLUTION_OF_STD * std:
                problem(
                    f"{where}: resolution {step:.4g} {target} is coarser than "
                    f"{RESOLUTION_OF_STD * std:.3g} {target} ({RESOLUTION_OF_STD:.0%} of the training std)"
                )
                fine = False
        if fine:
            ok(
                f"{canonical} <- {entry.message}.{entry.signal} [{unit} x {factor:g} -> {target}], "
                f"range {lo:g}..{hi:g} {target}"
            )

    for name in mapping.input_messages():
        message = messages.get(name)
        if message is None:
            continue
        cfg = mapping.message_settings(name)
        where = f"messages.{name}"
        bad = len(out)
        if name not in mapping.messages and settings.mapping is not None:
            problem(f"{where}: no cycle time, timeout or E2E settings for this message")
        if cfg.cycle_ms > SAMPLE_MS + 1e-9:
            problem(
                f"{where}: cycle {cfg.cycle_ms:g} ms is slower than the 50 Hz sampling "
                f"({SAMPLE_MS:g} ms): samples would repeat old values"
            )
        dbc_cycle = getattr(message, "cycle_time", None)
        timeout_ms = cfg.timeout_s * 1000.0
        if len(out) > bad:
            pass  # a too slow cycle: one line, not its consequences too
        elif dbc_cycle and abs(dbc_cycle - cfg.cycle_ms) > 1e-6:
            problem(f"{where}: cycle_ms {cfg.cycle_ms:g} but the database says {dbc_cycle} ms")
        elif timeout_ms < cfg.cycle_ms:
            problem(
                f"{where}: timeout {timeout_ms:g} ms is shorter than its cycle {cfg.cycle_ms:g} ms"
            )
        elif timeout_ms > MAX_TIMEOUT_MS:
            problem(f"{where}: timeout {timeout_ms:g} ms lets the gateway act on stale values")
        data_bits = used_bits.get(name, set())
        if cfg.crc:
            if not message.is_extended_frame or message.length != 8:
                problem(f"{where}: crc needs an 8-byte J1939 (29-bit) frame")
            elif data_bits & set(range(56, 64)):
                problem(f"{where}: crc is on but a mapped signal uses byte 7")
        if cfg.counter is True and data_bits & set(range(48, 52)):
            problem(f"{where}: counter is on but a mapped signal uses byte 6 bits 0-3")
        if isinstance(cfg.counter, str) and _signal(message, cfg.counter) is None:
            problem(f"{where}: no counter signal {cfg.counter}")
        if len(out) == bad:
            e2e = [x for x, on in (("counter", cfg.counter), ("crc", cfg.crc)) if on] or ["none"]
            ok(
                f"{name}: {message.frame_id:#010x}, every {cfg.cycle_ms:g} ms, timeout "
                f"{timeout_ms:g} ms, E2E: {' + '.join(e2e)} (timeout always)"
            )
    for name in mapping.messages:
        if name not in mapping.input_messages():
            problem(f"messages.{name}: carries no mapped input")

    _check_own_address(settings, mapping.input_messages(), messages, ok, problem)

    cmd = mapping.command
    message = messages.get(cmd.message)
    if message is None:
        problem(f"command: {Path(dbc).name} has no message {cmd.message}")
    else:
        bad = len(out)
        fields = {
            "phase": cmd.phase,
            "confidence": cmd.confidence,
            "regen": cmd.regen,
            "power_limit": cmd.power_limit,
            "fault": cmd.fault,
            "energy": cmd.energy,
        }
        for key, signal_name in fields.items():
            if signal_name is not None and _signal(message, signal_name) is None:
                problem(f"command.{key}: message {cmd.message} has no signal {signal_name}")
        phase_sig = _signal(message, cmd.phase)
        if phase_sig is not None:
            hi = phase_sig.maximum if phase_sig.maximum is not None else _raw_limit(phase_sig, True)
            wide = {p: v for p, v in cmd.phase_values.items() if not 0 <= v <= hi}
            if wide:
                problem(f"command.phase_values: {wide} outside {cmd.phase}'s range")
        if cmd.crc and (not message.is_extended_frame or message.length != 8):
            problem("command: crc needs an 8-byte J1939 (29-bit) frame")
        if len(out) == bad and all(f.ok for f in out):  # the gateway's own loader, last
            try:
                codec = MappedCodec(mapping, settings.gateway.dbc)
                sa = codec.frame_id(cmd.message, settings.gateway.source_address) & 0xFF
                ok(
                    f"command {cmd.message}: {codec.frame_id(cmd.message, sa):#010x}, source address {sa:#04x}"
                )
            except (MappingError, ValueError) as exc:
                problem(f"mapping: {exc}")
    return out


def _check_own_address(
    settings: Settings,
    input_messages: Any,
    messages: dict[str, Any],
    ok: Any,
    problem: Any,
) -> None:
    """The gateway's own J1939 address (the one it claims and commands from) must be no
    machine message's source address: two nodes would send from one address."""
    own = settings.j1939_address()
    found = False
    for name in sorted(input_messages):
        message = messages.get(name)
        if message is None or not message.is_extended_frame:
            continue
        if message.frame_id & 0xFF == own:
            found = True
            problem(
                f"j1939: the gateway's own address {own:#04x} is the source address of machine "
                f"message {name} ({message.frame_id:#010x}): set j1939.preferred_address "
                "to an address no other node uses"
            )
    if own in settings.bus.source_addresses:
        found = True
        problem(
            f"j1939: the gateway's own address {own:#04x} is in bus.source_addresses "
            "(a machine controller's address): set j1939.preferred_address to another"
        )
    if not found:
        ok(f"j1939: own address {own:#04x} is no machine message's source address")


def _raw_limit(sig: Any, upper: bool) -> float:
    """The physical extreme a signal's raw bits can carry (no min/max in the database)."""
    if sig.is_signed:
        raw = (1 << (sig.length - 1)) - 1 if upper else -(1 << (sig.length - 1))
    else:
        raw = (1 << sig.length) - 1 if upper else 0
    value = raw * sig.scale + sig.offset
    return float(value) if math.isfinite(value) else 0.0
