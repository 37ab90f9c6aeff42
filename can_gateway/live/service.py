"""The live gateway: a python-can bus around the Pipeline, on an asyncio loop.

    bus -> (fd reader or Notifier thread) -> bounded queue (drops counted)
        -> TickDriver(Pipeline) on the frames' clock -> 50 Hz commands -> bus

What lives here is lifecycle and I/O policy only: opening the bus, reading
it without a thread where it has a file descriptor, reopening it with
exponential backoff when the interface goes down or away (never exiting for
that), retrying a full transmit queue briefly and then counting the drop,
logging bus-fault changes once, and on SIGTERM/SIGINT sending one last
"Phase unknown, RegenEnable 0" before closing. Decisions are the Pipeline's.

No stale commands: after a host stall the ticks owed are all decided (and
reported to on_tick, so live still equals replay), but of the ticks that one
pass of the loop decides, those more than a period overdue send nothing
when a newer one's command goes out; they are counted as `stale_skipped`
(status line, metric). A stop
signal that came during the stall is taken before the owed work.

The J1939 claim's 250 ms hold on the wire too: the pipeline holds commands (and its
node holds DM1 and answers) until 250 ms of tick time after the Address Claimed that
opened a claim; when that frame left late (a stall before the first pass of the
loop, or the ticks after a move decided together), the frames of the ticks after it
would follow it within less than 250 ms. So nothing but Address Claimed leaves until
CLAIM_WAIT_S on our clock after such an Address Claimed was sent: the commands of
those ticks are counted in `claim_held` (and in the commands-held metric), the
node's other frames (a DM1, an answer) as dropped, reason `claim_pending`.

Ticks: tick T (on the absolute 20 ms grid, wall clock, the clock python-can
stamps frames with) runs at T + settle_s, after every frame stamped before T
has been applied; so the live decisions are those a replay of the received
frames gives (`recorder` captures exactly what was applied).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import signal
import time
from collections.abc import Callable
from typing import Any

from can_gateway.config import Settings
from can_gateway.core.contracts import Frame
from can_gateway.core.e2e import pgn_of
from can_gateway.core.j1939 import CLAIM_WAIT_S, Pgn
from can_gateway.gateway.pipeline import NETWORK_PGNS, Pipeline, TickResult
from can_gateway.gateway.ticks import TickDriver
from can_gateway.live import bus as busmod

# A frame stamped more than RESTAMP_AHEAD_S ahead of our clock, or more than RESTAMP_BEHIND_S
# behind it, comes from an interface with another clock (or none): it gets our clock's time.
# A frame less old than that keeps its stamp: it waited in our socket while we were held up,
# and our time for it would put old values into the current tick (and, stamped after frames
# that kept theirs, look like the clock stepping back, which restarts the tick grid).
RESTAMP_AHEAD_S = 1.0
RESTAMP_BEHIND_S = 60.0
HEALTHY_AFTER_S = 5.0  # a bus open this long resets the reconnect backoff
READ_BURST = 256  # frames read per readiness callback before yielding to the loop
METRICS_EVERY_TICKS = 25
# Events of normal work, logged at info (the rest are warnings: faults, clock steps, ...)
ROUTINE_EVENTS = frozenset({"y_cycle"})
# After a stall, this long on the event loop before the owed ticks: a SIGTERM that came
# meanwhile waits in asyncio's self-pipe and needs a loop pass or two to reach _on_signal.
STOP_CHECK_S = 0.001


def _notify() -> Any:
    """can_gateway.live.notify if present (sd_notify; no-ops without NOTIFY_SOCKET)."""
    try:
        from can_gateway.live import notify
    except ImportError:
        return None
    return notify


class GatewayService:
    """One gateway on one bus. `await service.run()` returns 0 after SIGTERM/SIGINT or `stop()`."""

    def __init__(
        self,
        settings: Settings,
        pipeline: Pipeline,
        *,
        log: Any,
        metrics: Any | None = None,
        bus_factory: Callable[[], Any] | None = None,
        clock: Callable[[], float] = time.time,
        on_ready: Callable[[], None] | None = None,
        on_progress: Callable[[], None] | None = None,
        on_tick: Callable[[TickResult], None] | None = None,
        recorder: Callable[[Frame], None] | None = None,
        handle_signals: bool = True,
    ) -> None:
        self.settings = settings
        self.pipeline = pipeline
        self.log = log
        self.metrics = metrics
        self.clock = clock
        self.driver = TickDriver(pipeline, recorder=recorder)
        notify = _notify()
        self._notify = notify
        self.on_ready = (
            on_ready
            if on_ready is not None
            else (lambda: notify and notify.ready("gateway running"))
        )
        self.on_progress = (
            on_progress if on_progress is not None else (lambda: notify and notify.watchdog())
        )
        self.on_tick = on_tick
        self.handle_signals = handle_signals
        filters = busmod.acceptance_filters(
            pipeline.codec,
            pipeline.machine_messages,
            settings.bus.source_addresses,
            NETWORK_PGNS if pipeline.node is not None else (),
        )
        self._bus_factory = (
            bus_factory
            if bus_factory is not None
            else (lambda: busmod.open_bus(settings.bus, filters))
        )

        self.queue: collections.deque[Any] = collections.deque()
        self.queue_size = settings.bus.receive_queue_size
        self.queue_drops = 0
        self.tx_drops: dict[str, int] = {}
        self.tx_refused = 0
        self.stale_skipped = 0  # commands of owed ticks not sent: a newer tick's went instead
        self.claim_held = 0  # commands not sent: the claim had not stood 250 ms on the wire
        self._claim_source: int | None = None  # the address of our latest Address Claimed
        self._claim_left = -math.inf  # our clock when the Address Claimed opening it left
        self.restamped = 0
        self.reconnects = 0
        self.bus: Any | None = None
        self._notifier: Any | None = None
        self._fd: int | None = None
        self._bus_was_open = False
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = asyncio.Event()
        # set by a received frame or stop(): the main loop's wait ends early
        self._woken = False
        self._waiter: asyncio.Future[None] | None = None
        self._reconnect_task: asyncio.Task[None] | None = None
        self._backoff_s = settings.bus.reconnect_initial_s
        self._opened_at = -math.inf
        self.last_progress = -math.inf  # monotonic time of the last tick
        self.ready = False

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        """Ask the service to end (safe command, close, return 0)."""
        self._stop.set()
        self._wake_up()

    def _wake_up(self) -> None:
        self._woken = True
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def run(self) -> int:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._woken = False
        if self.handle_signals:
            for sig in (signal.SIGTERM, signal.SIGINT):
                # Outside the main thread this fails: then the caller stops us.
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    self._loop.add_signal_handler(sig, self._on_signal, sig)
        try:
            await self._connect()
            if self._stop.is_set():
                return 0
            self.driver.start(self.clock())
            self.ready = True
            self.log.info(
                "gateway ready",
                interface=self.settings.bus.interface,
                channel=self.settings.bus.channel,
            )
            self.on_ready()
            watchdog = asyncio.ensure_future(self._watchdog())
            try:
                await self._main_loop()
            finally:
                watchdog.cancel()
        finally:
            self._shutdown()
        return 0

    def _on_signal(self, sig: int) -> None:
        self.log.info("stopping", signal=signal.Signals(sig).name)
        self.stop()

    def _shutdown(self) -> None:
        """Last words on the bus: Phase unknown, RegenEnable 0, then TSC1 override off; then close."""
        if self._reconnect_task is not None:
            self._reconnect_task.cancel()
        if self._notify is not None:
            self._notify.stopping("gateway stopping")
        if self.bus is not None:
            safe = self.pipeline.safe_command()
            sent = safe is not None and self._send(*safe)
            self.log.info(
                "safe command sent" if sent else "safe command not sent",
                phase="unknown",
                regen=False,
                **({} if safe is not None else {"reason": "no J1939 address held"}),
            )
            engine = self.pipeline.safe_engine_command()
            if engine is not None:  # the very last frame: the engine's own governor again
                sent = self._send(*engine)
                self.log.info(
                    "engine override off sent" if sent else "engine override off not sent",
                    tsc1_mode=0,
                )
        self._close_bus()
        if self.metrics is not None:
            self.metrics.sync(self.pipeline, self.queue_drops)
        self.log.info(
            "gateway stopped",
            ticks=self.pipeline.counters.ticks,
            stale_commands_skipped=self.stale_skipped,
            claim_commands_held=self.claim_held,
            queue_drops=self.queue_drops,
            tx_drops=sum(self.tx_drops.values()),
        )

    # ------------------------------------------------------------------ bus open / reopen
    async def _connect(self) -> None:
        """Open the bus; on a vanished interface retry with exponential backoff until stopped."""
        delay = self._backoff_s
        announced = False
        while not self._stop.is_set():
            try:
                bus = self._bus_factory()
            except busmod.BusConfigError:
                raise
            except Exception as exc:
                if not self._retryable(exc):
                    raise
                if not announced:
                    self.log.warning("bus unavailable, retrying", error=str(exc), retry_s=delay)
                    announced = True
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._stop.wait(), delay)
                delay = min(delay * 2, self.settings.bus.reconnect_max_s)
                self._backoff_s = delay
                continue
            self._attach(bus)
            self._opened_at = time.monotonic()
            if self._bus_was_open:
                self.reconnects += 1
                if self.metrics is not None:
                    self.metrics.reconnects.inc()
                self.log.info("bus reopened", reconnects=self.reconnects)
            self._bus_was_open = True
            if self.metrics is not None:
                self.metrics.bus_up.set(1)
            return

    def _retryable(self, exc: BaseException) -> bool:
        import can

        if busmod.is_reconnect_error(exc):
            return True
        # Vendor drivers report an unplugged adapter as an initialisation error.
        return isinstance(exc, can.CanInitializationError) and self._bus_was_open

    def _attach(self, bus: Any) -> None:
        import can

        assert self._loop is not None
        self.bus = bus
        fd = busmod.bus_fileno(bus)
        if fd is not None:
            self._fd = fd
            self._loop.add_reader(fd, self._on_readable)
            return
        loop = self._loop
        service = self

        class _Listener(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                loop.call_soon_threadsafe(service._push, msg)

            def on_error(self, exc: Exception) -> None:
                loop.call_soon_threadsafe(service._bus_failed, exc)

        self._notifier = can.Notifier(bus, [_Listener()], timeout=0.1)

    def _close_bus(self) -> None:
        if self._fd is not None and self._loop is not None:
            with contextlib.suppress(ValueError, OSError):
                self._loop.remove_reader(self._fd)
        self._fd = None
        if self._notifier is not None:
            with contextlib.suppress(Exception):
                self._notifier.stop(timeout=0.2)
            self._notifier = None
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None
        if self.metrics is not None:
            self.metrics.bus_up.set(0)

    def _bus_failed(self, exc: BaseException) -> None:
        """Reading or writing failed: close, and reopen in the background; ticks go on meanwhile."""
        if self.bus is None or self._stop.is_set():
            return
        # A bus that fails soon after it opened (interface still down) keeps backing off;
        # one that ran for a while starts again from the initial delay.
        bus_cfg = self.settings.bus
        if time.monotonic() - self._opened_at < HEALTHY_AFTER_S:
            self._backoff_s = min(
                max(self._backoff_s, bus_cfg.reconnect_initial_s) * 2, bus_cfg.reconnect_max_s
            )
        else:
            self._backoff_s = bus_cfg.reconnect_initial_s
        self.log.warning(
            "bus lost, reconnecting",
            error=str(exc),
            errno=busmod.error_errno(exc),
            retry_s=self._backoff_s,
        )
        self._close_bus()
        if self._reconnect_task is None or self._reconnect_task.done():
            self._reconnect_task = asyncio.ensure_future(self._reconnect())

    async def _reconnect(self) -> None:
        with contextlib.suppress(TimeoutError):  # first wait, then reopen
            await asyncio.wait_for(self._stop.wait(), self._backoff_s)
        try:
            await self._connect()
        except Exception as exc:  # a reopen that fails for another reason: keep trying, slowly
            self.log.error("bus reopen failed", error=str(exc))
            await asyncio.sleep(self.settings.bus.reconnect_max_s)
            self._reconnect_task = asyncio.ensure_future(self._reconnect())

    # ------------------------------------------------------------------ receive
    def _on_readable(self) -> None:
        bus = self.bus
        if bus is None:
            return
        try:
            for _ in range(READ_BURST):
                msg = bus.recv(0.0)
                if msg is None:
                    break
                self._push(msg)
        except Exception as exc:
            self._bus_failed(exc)

    def _read_backlog(self) -> None:
        for _ in range(max(1, self.queue_size // READ_BURST)):
            before = len(self.queue) + self.queue_drops
            self._on_readable()
            if len(self.queue) + self.queue_drops - before < READ_BURST:
                return

    def _push(self, msg: Any) -> None:
        """Into the bounded queue; when it is full the oldest frame goes, counted."""
        if len(self.queue) >= self.queue_size:
            self.queue.popleft()
            self.queue_drops += 1
        self.queue.append(msg)
        self._wake_up()

    def _drain(self) -> list[TickResult]:
        """Apply the queued frames; the results of the ticks they completed or made due."""
        queue = self.queue
        driver = self.driver
        now = self.clock()
        out: list[TickResult] = []
        while queue:
            msg = queue.popleft()
            t = msg.timestamp
            if (
                not isinstance(t, float | int)
                or not math.isfinite(t)
                or t - now > RESTAMP_AHEAD_S
                or now - t > RESTAMP_BEHIND_S
            ):
                t = now  # an interface with another clock (or none): our receive time
                self.restamped += 1
            results = driver.frame(
                Frame(
                    float(t),
                    msg.arbitration_id,
                    bytes(msg.data),
                    msg.is_extended_id,
                    msg.is_remote_frame,
                    msg.is_error_frame,
                )
            )
            if results:
                out.extend(results)
        return out

    # ------------------------------------------------------------------ ticks and send
    async def _main_loop(self) -> None:
        settle = self.settings.gateway.settle_s
        ticks = 0
        while not self._stop.is_set():
            next_t = self.driver.next_tick_t
            delay = (next_t + settle - self.clock()) if next_t is not None else 0.02
            if delay > 0 and not self._woken:
                await self._wait(min(delay, 1.0))
            by_frame, self._woken = self._woken, False
            behind = self._owes_ticks(settle)
            if behind:
                # A stall: a stop asked for meanwhile comes before the owed work.
                await asyncio.sleep(STOP_CHECK_S)
            if self._stop.is_set():
                break
            if self._fd is not None and (behind or not by_frame):
                # A deadline tick or a stall: the loop may get here before the reader callback,
                # so take the kernel's backlog first; frames that did arrive are not timed out.
                # (Woken by a frame, the callback has just read the socket dry.)
                self._read_backlog()
            results = self._drain()
            results += self.driver.advance(self.clock() - settle)
            if results:
                self._handle(results)
                ticks += len(results)
                if self.metrics is not None and ticks >= METRICS_EVERY_TICKS:
                    self.metrics.sync(self.pipeline, self.queue_drops)
                    ticks = 0

    async def _wait(self, timeout: float) -> None:
        """Until a frame or stop() wakes us, at most `timeout` s (a future and a timer:
        asyncio.wait_for would make a task and a cancellation per tick)."""
        assert self._loop is not None
        waiter = self._loop.create_future()
        self._waiter = waiter
        timer = self._loop.call_later(timeout, _resolve, waiter)
        try:
            await waiter
        finally:
            timer.cancel()
            self._waiter = None

    def _owes_ticks(self, settle: float) -> bool:
        """More than one tick is overdue: the loop (or the host) stalled."""
        next_t = self.driver.next_tick_t
        return next_t is not None and self.clock() - settle - next_t >= self.pipeline.period

    def _handle(self, results: list[TickResult]) -> None:
        """Every result is reported; a command is sent unless it is stale: its tick is over a
        period overdue and a newer tick's command goes out in the same pass (after a stall)."""
        newest = len(results) - 1
        pipeline = self.pipeline
        # a decision is about the sample decision_lag_s before its tick (period, look-ahead,
        # the supervisor's lag): stale when its tick is more than a period overdue
        stale_before = self.clock() - self.settings.gateway.settle_s - pipeline.period
        stale_before -= pipeline.decision_lag_s
        for i, result in enumerate(results):
            for can_id, data in result.network:  # the J1939 node's frames: never stale
                claim = pgn_of(can_id) == Pgn.ADDRESS_CLAIMED
                if not claim and self._claim_pending():
                    self._drop("claim_pending")  # a DM1 or an answer: not before 250 ms
                elif self._send(can_id, data) and claim:
                    self._claim_sent(can_id & 0xFF)
            if result.command is not None:
                if self._claim_pending():
                    # the claim stands on the tick clock but its Address Claimed left late
                    self.claim_held += 1
                    if self.metrics is not None:
                        self.metrics.commands_held.inc(1 if result.engine_command is None else 2)
                elif i == newest or result.decision.t >= stale_before:
                    self._send(*result.command)
                    if result.engine_command is not None:
                        self._send(*result.engine_command)
                else:  # a stale tick's TSC1 is as stale as its GW_PhaseCommand
                    self.stale_skipped += 1
                    if self.metrics is not None:
                        self.metrics.stale_commands.inc()
            if self.metrics is not None:
                self.metrics.on_decision(result.decision.t, result.decision.phase)
            if self.on_tick is not None:
                self.on_tick(result)
        self.last_progress = time.monotonic()
        for event in self.pipeline.drain_events():
            log = self.log.info if event.name in ROUTINE_EVENTS else self.log.warning
            log(event.name, t=round(event.t, 3), **event.detail)
            if self.metrics is not None:
                self.metrics.on_event(event)

    def _claim_pending(self) -> bool:
        """Less than CLAIM_WAIT_S on our clock since our Address Claimed for a new address
        left: nothing but Address Claimed may follow it yet."""
        return self.clock() < self._claim_left + CLAIM_WAIT_S

    def _claim_sent(self, source: int) -> None:
        """Our Address Claimed from `source` left: a new address (the first claim, a move)
        opens a claim, whose 250 ms count from now on the wire; the same address again (an
        answer to a Request, a contention won) does not."""
        if source != self._claim_source:
            self._claim_source = source
            self._claim_left = self.clock()

    def _drop(self, reason: str) -> None:
        self.tx_drops[reason] = self.tx_drops.get(reason, 0) + 1
        if self.metrics is not None:
            self.metrics.tx_drops.labels(reason).inc()

    def _send(self, can_id: int, data: bytes) -> bool:
        """Send one of the gateway's own frames; a full TX queue is retried briefly, then dropped."""
        import can

        if not self.pipeline.may_send(can_id):
            self.tx_refused += 1  # only the gateway's own DBC messages ever leave
            self._drop("not_allowed")
            return False
        bus = self.bus
        if bus is None:
            self._drop("bus_down")
            return False
        msg = can.Message(arbitration_id=can_id, is_extended_id=True, data=data, check=False)
        retries = self.settings.bus.send_retries
        for attempt in range(retries + 1):
            try:
                bus.send(msg, timeout=self.settings.bus.send_retry_delay_s)
            except Exception as exc:
                if busmod.is_tx_full(exc) and attempt < retries:
                    time.sleep(self.settings.bus.send_retry_delay_s)
                    continue
                if busmod.is_tx_full(exc):
                    self._drop("tx_full")
                    return False
                if busmod.is_reconnect_error(exc) or isinstance(exc, can.CanError | OSError):
                    self._drop("bus_error")
                    self._bus_failed(exc)
                    return False
                # A driver raising something else: count it, say it once, keep ticking.
                if "send_error" not in self.tx_drops:
                    self.log.error("send failed", error=f"{type(exc).__name__}: {exc}")
                self._drop("send_error")
                return False
            if self.metrics is not None:
                self.metrics.frames_out.inc()
            return True
        return False

    # ------------------------------------------------------------------ watchdog
    async def _watchdog(self) -> None:
        """Calls on_progress (WATCHDOG=1) only while ticks really happen."""
        notify = self._notify
        interval = notify.watchdog_interval() if notify is not None else None
        interval = interval or 0.5  # no systemd watchdog: still call a custom on_progress
        stall_s = self.settings.gateway.stall_s
        pings = 0
        while True:
            if time.monotonic() - self.last_progress < stall_s:
                self.on_progress()
                pings += 1
                if notify is not None and pings % 4 == 1:
                    notify.status(self.status_line())  # `systemctl status` shows it
            await asyncio.sleep(interval)

    def status_line(self) -> str:
        c = self.pipeline.counters
        return (
            f"frames {c.frames_in} in, {sum(c.rejected.values())} rejected, {c.frames_out} commands, "
            f"queue drops {self.queue_drops}, tx drops {sum(self.tx_drops.values())}, "
            f"stale commands skipped {self.stale_skipped}"
        )


def _resolve(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


def build_service(
    settings: Settings, *, model: str | None = None, log: Any, **kwargs: Any
) -> GatewayService:
    """Pipeline + metrics (+ its HTTP endpoint) + service from settings; StartupError for the user."""
    from can_gateway.gateway.runtime import StartupError, build_pipeline
    from can_gateway.live.metrics import make_metrics

    try:
        metrics = make_metrics(settings.metrics.enabled)
    except ModuleNotFoundError:
        raise StartupError(
            "metrics.enabled needs prometheus-client: pip install 'can-gateway[metrics]'"
        ) from None
    pipeline = build_pipeline(settings, model, metrics=metrics)
    if metrics is not None:
        try:
            metrics.serve(settings.metrics.address, settings.metrics.port)
        except OSError as exc:
            raise StartupError(
                f"metrics endpoint {settings.metrics.address}:{settings.metrics.port}: {exc.strerror}"
            ) from None
    return GatewayService(settings, pipeline, log=log, metrics=metrics, **kwargs)
