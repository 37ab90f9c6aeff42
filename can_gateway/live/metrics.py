"""Optional Prometheus endpoint (prometheus-client, the `metrics` extra).

The pipeline knows nothing of this: the service copies the pipeline's
counters here after each batch of work (as deltas), and the pipeline's
inference hook feeds the latency histogram.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from prometheus_client import Counter, Gauge, Histogram

    from can_gateway.core.contracts import Event
    from can_gateway.gateway.pipeline import Pipeline


# One row a metric, in the order they are registered (the endpoint lists them so):
# (attribute, kind, name, help, labels, histogram buckets or None: the default ones).
_METRICS: tuple[tuple[str, str, str, str, tuple[str, ...], tuple[float, ...] | None], ...] = (
    ("frames_in", "counter", "can_gateway_frames_in", "CAN frames received", (), None),
    ("frames_out", "counter", "can_gateway_frames_out", "Commands sent on the bus", (), None),
    (
        "rejected",
        "counter",
        "can_gateway_frames_rejected",
        "Received frames rejected, by reason",
        ("reason",),
        None,
    ),
    (
        "queue_drops",
        "counter",
        "can_gateway_queue_drops",
        "Received frames dropped because the queue was full",
        (),
        None,
    ),
    (
        "tx_drops",
        "counter",
        "can_gateway_tx_drops",
        "Commands not sent, by reason",
        ("reason",),
        None,
    ),
    (
        "stale_commands",
        "counter",
        "can_gateway_stale_commands_skipped",
        "Commands of ticks owed after a stall, not sent because a newer tick's was",
        (),
        None,
    ),
    ("error_frames", "counter", "can_gateway_error_frames", "Bus error frames received", (), None),
    (
        "reconnects",
        "counter",
        "can_gateway_bus_reconnects",
        "Bus reopened after it went away",
        (),
        None,
    ),
    (
        "decisions",
        "counter",
        "can_gateway_decisions",
        "Decisions (50 Hz ticks), by phase",
        ("phase",),
        None,
    ),
    (
        "decision_faults",
        "counter",
        "can_gateway_decision_faults",
        "Decisions with a fault, by fault code (out_of_distribution, input_timeout, ...)",
        ("fault",),
        None,
    ),
    (
        "out_of_distribution",
        "gauge",
        "can_gateway_out_of_distribution",
        "1 while the inputs are outside the model's training envelope",
        (),
        None,
    ),
    (
        "inference",
        "histogram",
        "can_gateway_inference_seconds",
        "Model inference time per window",
        (),
        (5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 5e-2),
    ),
    (
        "phase_duration",
        "histogram",
        "can_gateway_phase_duration_seconds",
        "How long each supervised phase lasted",
        ("phase",),
        (0.5, 1, 2, 3, 5, 8, 13, 20, 40, 90),
    ),
    ("bus_up", "gauge", "can_gateway_bus_up", "1 while the bus is open", (), None),
    (
        "recovered_energy",
        "gauge",
        "can_gateway_recovered_energy_joules",
        "Estimated energy recovered by regeneration since start",
        (),
        None,
    ),
    (
        "recovered_energy_cycle",
        "gauge",
        "can_gateway_recovered_energy_cycle_joules",
        "Estimated energy recovered in the current Y cycle",
        (),
        None,
    ),
    (
        "y_cycles",
        "counter",
        "can_gateway_y_cycles",
        "Y cycles completed: a loading (re-digs merged) and an unloading (core/cycles.py)",
        (),
        None,
    ),
    (
        "cycle_time",
        "histogram",
        "can_gateway_y_cycle_seconds",
        "Y cycle time, from a loading's start to the next cycle's",
        (),
        (15, 20, 25, 30, 35, 40, 50, 60, 90, 120, 180),
    ),
    (
        "commands_held",
        "counter",
        "can_gateway_commands_held",
        "GW_PhaseCommand/TSC1 frames decided but not sent: the J1939 claim did not stand "
        "(250 ms after its Address Claimed, on the tick clock or on the wire)",
        (),
        None,
    ),
    (
        "network_frames_in",
        "counter",
        "can_gateway_j1939_frames_in",
        "J1939 network-management frames received (Address Claimed, Request, ...)",
        (),
        None,
    ),
    (
        "network_frames_out",
        "counter",
        "can_gateway_j1939_frames_out",
        "Frames the J1939 node sent (Address Claimed, answers, NACK, DM1, BAM)",
        (),
        None,
    ),
    (
        "network_events",
        "counter",
        "can_gateway_j1939_events",
        "J1939 node events, by kind (claiming, claim_stands, address_lost, ...)",
        ("kind",),
        None,
    ),
    (
        "j1939_address",
        "gauge",
        "can_gateway_j1939_address",
        "The J1939 address the gateway holds or claims (-1: none)",
        (),
        None,
    ),
    (
        "j1939_claimed",
        "gauge",
        "can_gateway_j1939_claimed",
        "1 while the gateway's address claim stands (commands may go out)",
        (),
        None,
    ),
)


class Metrics:
    """Counters, a latency histogram and phase durations in their own registry."""

    # Made from _METRICS in __init__; declared here for the type checker.
    frames_in: Counter
    frames_out: Counter
    rejected: Counter
    queue_drops: Counter
    tx_drops: Counter
    stale_commands: Counter
    error_frames: Counter
    reconnects: Counter
    decisions: Counter
    decision_faults: Counter
    out_of_distribution: Gauge
    inference: Histogram
    phase_duration: Histogram
    bus_up: Gauge
    recovered_energy: Gauge
    recovered_energy_cycle: Gauge
    y_cycles: Counter
    cycle_time: Histogram
    commands_held: Counter
    network_frames_in: Counter
    network_frames_out: Counter
    network_events: Counter
    j1939_address: Gauge
    j1939_claimed: Gauge

    def __init__(self) -> None:
        from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

        self.registry = CollectorRegistry()
        for attribute, kind, name, help_text, labels, buckets in _METRICS:
            if kind == "histogram":
                metric: Counter | Gauge | Histogram = Histogram(
                    name,
                    help_text,
                    labels,
                    buckets=buckets or Histogram.DEFAULT_BUCKETS,
                    registry=self.registry,
                )
            else:
                made = Counter if kind == "counter" else Gauge
                metric = made(name, help_text, labels, registry=self.registry)
            setattr(self, attribute, metric)
        self._seen: dict[str, int] = {}
        self._phase: str | None = None
        self._phase_since = 0.0

    def observe_inference(self, seconds: float) -> None:
        self.inference.observe(seconds)

    def _delta(self, key: str, value: int) -> int:
        previous = self._seen.get(key, 0)
        self._seen[key] = value
        return max(0, value - previous)

    def sync(self, pipeline: Pipeline, queue_drops: int = 0) -> None:
        """Copy the pipeline's counters (monotonic) as increments."""
        c = pipeline.counters
        self.frames_in.inc(self._delta("frames_in", c.frames_in))
        self.error_frames.inc(self._delta("error_frames", c.error_frames))
        self.queue_drops.inc(self._delta("queue_drops", queue_drops))
        for reason, n in c.rejected.items():
            self.rejected.labels(reason).inc(self._delta(f"rejected.{reason}", n))
        for phase, n in c.phase_ticks.items():
            self.decisions.labels(phase).inc(self._delta(f"phase.{phase}", n))
        for fault, n in c.fault_ticks.items():
            self.decision_faults.labels(fault).inc(self._delta(f"fault.{fault}", n))
        self.out_of_distribution.set(1 if pipeline.ood_active else 0)
        self.commands_held.inc(self._delta("commands_held", c.commands_held))
        self.network_frames_in.inc(self._delta("network_in", c.network_in))
        self.network_frames_out.inc(self._delta("network_out", c.network_out))
        for kind, n in c.network_events.items():
            self.network_events.labels(kind).inc(self._delta(f"j1939.{kind}", n))
        node = pipeline.node
        if node is not None:
            address = node.address
            self.j1939_address.set(-1 if address is None else address)
            self.j1939_claimed.set(1 if node.may_send_commands else 0)
        account = pipeline.regen_account
        self.recovered_energy.set(account.total_energy_j)
        self.recovered_energy_cycle.set(account.cycle_energy_j)
        self.y_cycles.inc(self._delta("y_cycles", c.y_cycles))

    def on_event(self, event: Event) -> None:
        """An event of the pipeline: a completed Y cycle's time goes into its histogram."""
        if event.name == "y_cycle":
            cycle_s = event.detail.get("cycle_s")
            if isinstance(cycle_s, float | int):
                self.cycle_time.observe(cycle_s)

    def on_decision(self, t: float, phase: str) -> None:
        if phase != self._phase:
            if self._phase is not None:
                self.phase_duration.labels(self._phase).observe(max(0.0, t - self._phase_since))
            self._phase, self._phase_since = phase, t

    def serve(self, address: str, port: int) -> None:
        from prometheus_client import start_http_server

        start_http_server(port, addr=address, registry=self.registry)


def make_metrics(enabled: bool) -> Metrics | None:
    """A Metrics object when enabled; ModuleNotFoundError (clear) when prometheus-client is missing."""
    if not enabled:
        return None
    return Metrics()
