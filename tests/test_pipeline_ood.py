"""The out-of-distribution guard and the per-machine calibration inside the pipeline."""

from __future__ import annotations

import cantools
import gateway_fixtures
import numpy as np
import pytest
from gateway_fixtures import cycle_signals, frames_from_signals

from can_gateway.config import Settings
from can_gateway.core.ood import PRESSURE_SIGNALS
from can_gateway.core.signals import COMMAND_MESSAGE, INPUT_SIGNALS
from can_gateway.core.strategy import RegenCommand, RegenReason
from can_gateway.gateway.runtime import build_pipeline
from can_gateway.replay import replay_frames

PRESSURES = [INPUT_SIGNALS.index(n) for n in PRESSURE_SIGNALS]


class AlwaysRegen:
    """A strategy that asks for regeneration on every sample: whatever gets through shows."""

    def step(self, t, phase, speed, accel, boom, direction, valid):  # noqa: ANN001, ANN201
        return RegenCommand(True, 20.0, RegenReason.REGENERATING)


# gateway_fixtures' module-scoped models, under the names the tests ask for
model_with_envelope = gateway_fixtures.model_with_envelope
model_without_envelope = gateway_fixtures.model_path  # the tiny model has no envelope


def scaled(signals: np.ndarray, gain: float) -> np.ndarray:
    out = signals.copy()
    out[:, PRESSURES] *= gain
    limits = np.array([400.0, 50.0, 3.0, 500.0, 400.0])  # the DBC ranges: the bus clips
    return np.clip(out, -limits, limits)


def run(pipeline, signals):
    decisions, commands = [], []
    stats = replay_frames(
        pipeline,
        frames_from_signals(pipeline.codec, signals),
        on_decision=decisions.append,
        # GW_PhaseCommand only (TSC1 follows it every tick)
        on_command=lambda t, i, d: (
            commands.append(d) if i == pipeline.commands.command_id else None
        ),
    )
    pipeline.events = list(stats.events)  # replay drained them; keep them for the test
    return decisions, commands


def test_in_envelope_inputs_are_never_out_of_distribution(model_with_envelope) -> None:
    sig, _ = cycle_signals(cycles=3, seed=5)
    pipeline = build_pipeline(Settings(), model_with_envelope)
    decisions, _ = run(pipeline, sig)
    assert pipeline.ood_guard is not None
    assert not any(d["fault"] == "out_of_distribution" for d in decisions)
    assert pipeline.counters.out_of_distribution == 0


def test_foreign_inputs_give_the_ood_fault_in_the_decision_and_the_command(
    model_with_envelope,
) -> None:
    sig, _ = cycle_signals(cycles=3, seed=5)
    pipeline = build_pipeline(Settings(), model_with_envelope)
    pipeline.strategy = AlwaysRegen()
    decisions, commands = run(pipeline, scaled(sig, 3.0))
    message = cantools.database.load_file(str(pipeline.codec.path)).get_message_by_name(
        COMMAND_MESSAGE
    )
    # the J1939 claim holds the first commands back (decided, not sent): the commands are
    # those of the last decisions, one each
    held = pipeline.counters.commands_held // 2  # GW_PhaseCommand + TSC1 a tick
    assert held == 13 and len(commands) == len(decisions) - held
    ood_decisions = [d for d in decisions if d["fault"] == "out_of_distribution"]
    ood = [
        (d, message.decode(data, decode_choices=False))
        for d, data in zip(decisions[held:], commands, strict=True)
        if d["fault"] == "out_of_distribution"
    ]
    assert len(ood) > 0.8 * len(decisions)
    assert all(d["phase"] == "unknown" and not d["regen"] for d in ood_decisions)
    for d, v in ood:
        assert d["phase"] == "unknown" and d["regen"] is False and d["confidence"] == 0.0
        assert (v["Phase"], v["RegenEnable"], v["FaultCode"]) == (3, 0, 7)
    assert pipeline.counters.out_of_distribution == len(ood_decisions)
    assert pipeline.counters.fault_ticks["out_of_distribution"] == len(ood_decisions)
    names = [e.name for e in pipeline.drain_events()]
    assert "out_of_distribution" in names


def test_the_window_keeps_filling_while_ood_and_phases_return_after(model_with_envelope) -> None:
    sig, _ = cycle_signals(cycles=14, seed=6)
    n = len(sig) // 14  # one 10.5 s cycle
    # 2 cycles in the envelope, 2 with 3x pressures, 10 in the envelope: the level (60 s decay)
    # falls from 3x these peaks back under its limit within about 45 s, then 15 s exit_s
    mixed = np.concatenate([sig[: 2 * n], scaled(sig[2 * n : 4 * n], 3.0), sig[4 * n :]])
    pipeline = build_pipeline(Settings(), model_with_envelope)
    decisions, _ = run(pipeline, mixed)
    ood = [d for d in decisions if d["fault"] == "out_of_distribution"]
    assert len(ood) > n
    assert all(d["phase"] == "unknown" and not d["regen"] for d in ood)
    # the model kept scoring through the OOD stretch (no window refill per sample): raw phases
    # (the input monitor's own plausibility rules may still reject a jump now and then)
    assert np.mean([d["raw_phase"] != "unknown" for d in ood]) > 0.8
    faults = [d["fault"] for d in decisions]
    last = len(faults) - 1 - faults[::-1].index("out_of_distribution")
    assert last < 12 * n  # cleared within the clean tail
    assert any(d["phase"] != "unknown" for d in decisions[last + 1 :])


def test_a_sidecar_without_envelope_runs_with_the_guard_off_and_says_so_once(
    model_without_envelope,
) -> None:
    sig, _ = cycle_signals(cycles=2, seed=5)
    pipeline = build_pipeline(Settings(), model_without_envelope)
    assert pipeline.ood_guard is None
    decisions, _ = run(pipeline, scaled(sig, 3.0))
    assert not any(d["fault"] == "out_of_distribution" for d in decisions)
    events = [e.name for e in pipeline.drain_events()]
    assert events.count("ood_guard_off") == 1


def test_calibration_maps_the_machine_onto_the_training_scales(model_with_envelope) -> None:
    sig, _ = cycle_signals(cycles=3, seed=5)
    third = {"gain": 1 / 3}
    settings = Settings.model_validate({"calibration": {name: third for name in PRESSURE_SIGNALS}})
    raw_rows: list[list[float]] = []
    pipeline = build_pipeline(settings, model_with_envelope)
    pipeline._on_sample = lambda t, row: raw_rows.append(row) if row is not None else None
    calibrated, _ = run(pipeline, scaled(sig, 3.0))
    reference, _ = run(build_pipeline(Settings(), model_with_envelope), sig)
    assert not any(d["fault"] == "out_of_distribution" for d in calibrated)
    same = np.mean([a["phase"] == b["phase"] for a, b in zip(calibrated, reference, strict=True)])
    assert same > 0.97
    # the on_sample hook sees the bus values, uncalibrated
    boom = INPUT_SIGNALS.index("BoomCylPressureDiff")
    assert np.median([r[boom] for r in raw_rows]) > 2.5 * np.median(sig[:, boom])


def test_a_calibration_made_for_another_model_is_reported(model_with_envelope) -> None:
    settings = Settings.model_validate({"calibration": {"model": "someone_else"}})
    pipeline = build_pipeline(settings, model_with_envelope)
    events = pipeline.drain_events()
    assert [e.name for e in events] == ["calibration_model_mismatch"]


def test_metrics_export_the_ood_decisions(model_with_envelope) -> None:
    pytest.importorskip("prometheus_client")
    from can_gateway.live.metrics import Metrics

    sig, _ = cycle_signals(cycles=2, seed=5)
    pipeline = build_pipeline(Settings(), model_with_envelope)
    run(pipeline, scaled(sig, 3.0))
    metrics = Metrics()
    metrics.sync(pipeline)
    value = metrics.registry.get_sample_value(
        "can_gateway_decision_faults_total", {"fault": "out_of_distribution"}
    )
    assert value == pipeline.counters.out_of_distribution > 0
