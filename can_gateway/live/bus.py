"""python-can bus from settings, with the DBC's acceptance filters, and the bus-error taxonomy.

Filters go to python-can, which hands them to the kernel on SocketCAN (other
interfaces filter in python-can). J1939 frames are matched by PGN: the mask
0x03FFFF00 ignores priority and source address, so OEM buses whose ECUs use
other addresses still pass; `source_addresses` narrows it to exact senders.

Which OS errors mean "the interface went away, reopen later" (ENETDOWN,
ENODEV, ...) and which mean "transmit queue full, retry briefly" (ENOBUFS) is
decided here, so the service's reconnect logic reads as policy.
"""

from __future__ import annotations

import errno
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, Protocol

from can_gateway.core.contracts import FrameCodec

if TYPE_CHECKING:
    import can


class BusOptions(Protocol):
    """What opening a bus needs of the settings (config.BusSettings is one)."""

    @property
    def interface(self) -> str: ...
    @property
    def channel(self) -> str: ...
    @property
    def bitrate(self) -> int | None: ...
    @property
    def options(self) -> dict[str, Any]: ...


PGN_MASK = 0x03FFFF00
EXACT_MASK = 0x1FFFFFFF

# The interface is down or gone: close, back off, reopen. Never a reason to exit.
RECONNECT_ERRNOS = frozenset(
    {errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.ENETUNREACH, errno.EBADF, errno.EIO}
)
# The transmit queue is full: retry a few times, then drop and count.
TX_FULL_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN})


class BusConfigError(ValueError):
    """The bus settings cannot work (unknown interface, bad option); one line."""


# The data page and PDU format of a J1939 identifier: a network-management PGN to any
# destination from any source.
PDU_FORMAT_MASK = 0x03FF0000


def acceptance_filters(
    codec: FrameCodec,
    message_names: tuple[str, ...],
    source_addresses: tuple[int, ...] = (),
    network_pgns: Iterable[int] = (),
) -> list[dict[str, Any]]:
    """python-can filters for the input messages: by PGN, or by PGN and each allowed source
    address; and for the J1939 node's `network_pgns` (Address Claimed, Request, ...) from any
    source to any destination."""
    filters: list[dict[str, Any]] = [
        {"can_id": (pgn << 8) & PDU_FORMAT_MASK, "can_mask": PDU_FORMAT_MASK, "extended": True}
        for pgn in sorted(network_pgns)
    ]
    for name in message_names:
        frame_id = codec.frame_id(name)
        if source_addresses:
            for sa in source_addresses:
                filters.append(
                    {
                        "can_id": (frame_id & PGN_MASK) | sa,
                        "can_mask": PGN_MASK | 0xFF,
                        "extended": True,
                    }
                )
        else:
            filters.append({"can_id": frame_id & PGN_MASK, "can_mask": PGN_MASK, "extended": True})
    return filters


def open_bus(settings: BusOptions, filters: list[dict[str, Any]] | None = None) -> can.BusABC:
    """Open the configured python-can bus. OSError/CanError propagate (the caller may retry)."""
    import can

    kwargs: dict[str, Any] = dict(settings.options)
    if settings.bitrate is not None:
        kwargs.setdefault("bitrate", settings.bitrate)
    try:
        return can.Bus(
            interface=settings.interface, channel=settings.channel, can_filters=filters, **kwargs
        )
    except can.CanInterfaceNotImplementedError as exc:
        raise BusConfigError(f"bus.interface {settings.interface!r}: {exc}") from None
    except TypeError as exc:
        raise BusConfigError(f"bus.options: {exc}") from None
    except OSError as exc:
        if is_reconnect_error(exc):
            raise  # the interface may come (back) later: the service retries
        if error_errno(exc) == errno.EAFNOSUPPORT:
            raise BusConfigError(
                f"bus.interface {settings.interface!r}: this kernel has no CAN socket support"
                " (load the can and can_raw modules, or choose another interface)"
            ) from None
        raise BusConfigError(
            f"cannot open bus {settings.interface!r} channel {settings.channel!r}: {exc}"
        ) from None


def error_errno(exc: BaseException) -> int | None:
    """The OS error number behind a python-can or OS exception, if any."""
    code = getattr(exc, "error_code", None)
    if isinstance(code, int):
        return code
    code = getattr(exc, "errno", None)
    if isinstance(code, int):
        return code
    cause = exc.__cause__ or exc.__context__
    return error_errno(cause) if cause is not None and cause is not exc else None


def is_reconnect_error(exc: BaseException) -> bool:
    code = error_errno(exc)
    if code in RECONNECT_ERRNOS:
        return True
    text = str(exc).lower()
    return "network is down" in text or "no such device" in text


def is_tx_full(exc: BaseException) -> bool:
    code = error_errno(exc)
    return code in TX_FULL_ERRNOS or "transmit buffer full" in str(exc).lower()


def bus_fileno(bus: can.BusABC) -> int | None:
    """A file descriptor asyncio can watch, or None (then a python-can Notifier thread reads)."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError, ValueError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None
