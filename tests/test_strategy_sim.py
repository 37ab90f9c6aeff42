"""The strategy on simulated Y cycles: supervisor on true phases -> strategy on bus signals.

Measures how much of the braking energy of loaded forward travel RegenEnable covers, and
that it never regenerates where it must not (after unloading, reversing, standing).
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from can_gateway.core.features import lowpass_alpha
from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S, Direction, Phase
from can_gateway.core.strategy import RegenStrategy, StrategyConfig
from can_gateway.core.supervisor import PhaseSupervisor, SupervisorConfig
from can_gateway.sim.simulate import SimulationResult, simulate

DT = SAMPLE_PERIOD_S


@pytest.fixture(scope="module")
def run() -> tuple[SimulationResult, dict[str, np.ndarray]]:
    sim = simulate(10, 11)
    n = len(sim.t)
    labels = sim.phase_clean.astype(np.int64)
    speed = sim.signals[:, INPUT_SIGNALS.index("VehicleSpeed")]
    direction = sim.signals[:, INPUT_SIGNALS.index("DirectionSelector")]
    boom = sim.signals[:, INPUT_SIGNALS.index("BoomCylPressureDiff")]
    # the strategy's own rules on perfect scores: each sample's decision at that sample (lag 0,
    # the evidence at full weight, no minimum: the supervisor follows the scores at once; the
    # live 200 ms of the supervisor's lag are the detection's, tested with the pipeline)
    sup = PhaseSupervisor(
        SupervisorConfig(
            lag_samples=0, evidence_weight=1.0, travel_self_loop_scale=0.5, min_travel_s=DT
        )
    )
    strategy = RegenStrategy(StrategyConfig(scope="loaded_forward"))  # the first strategy's
    alpha = lowpass_alpha(0.1)  # acceleration as the pipeline estimates it from bus speed
    filtered = float(speed[0])
    out: dict[str, np.ndarray] = {k: np.zeros(n) for k in ("enable", "power", "phase", "accel")}
    reasons = []
    for i in range(n):
        p = np.full(3, 0.02)
        p[labels[i]] = 0.96
        supervised = sup.step(sim.t[i], p, True)
        previous, filtered = filtered, filtered + alpha * (speed[i] - filtered)
        accel = (filtered - previous) / 3.6 / DT
        cmd = strategy.step(sim.t[i], supervised, speed[i], accel, boom[i], int(direction[i]), True)
        out["enable"][i], out["power"][i] = cmd.enable, cmd.power_limit_kw
        out["phase"][i], out["accel"][i] = supervised.phase, accel
        reasons.append(cmd.reason)
    out["speed"], out["direction"], out["labels"] = speed, direction, labels
    out["reason"] = np.array(reasons)
    return sim, out


def loaded_travel(labels: np.ndarray) -> np.ndarray:
    """Travel whose last non-travel phase was loading (truth)."""
    last = np.full(len(labels), -1)
    current = -1
    for i, label in enumerate(labels):
        if label != Phase.TRAVEL:
            current = label
        last[i] = current
    return (labels == Phase.TRAVEL) & (last == Phase.LOADING)


def test_regenerates_only_in_loaded_forward_travel(
    run: tuple[SimulationResult, dict[str, np.ndarray]],
) -> None:
    _, out = run
    on = out["enable"].astype(bool)
    assert on.any()
    assert not (on & ~loaded_travel(out["labels"])).any()
    assert not (on & (out["speed"] <= StrategyConfig().min_speed_kmh)).any()
    assert not (on & (out["direction"] != Direction.FORWARD)).any()
    assert np.all(out["power"][~on] == 0.0)
    assert np.all((out["power"][on] >= 0) & (out["power"][on] <= 80.0))


def test_covers_most_forward_braking_energy_after_loading(
    run: tuple[SimulationResult, dict[str, np.ndarray]],
) -> None:
    sim, out = run
    on = out["enable"].astype(bool)
    brake_w = sim.state["brake_power_w"]
    loaded = loaded_travel(out["labels"])
    forward = sim.state["velocity_mps"] > 0
    e_loaded = float(np.sum(brake_w[loaded]) * DT)
    e_forward = float(np.sum(brake_w[loaded & forward]) * DT)
    e_covered = float(np.sum(brake_w[loaded & on]) * DT)
    coverage = e_covered / e_forward
    # Missed: the first sample after loading, standing, the toggle interval, weak braking.
    assert coverage > 0.8
    toggles = int(np.count_nonzero(np.diff(on.astype(int))))
    cycles = len(sim.cycles_info)
    missed = Counter(out["reason"][loaded & forward & (brake_w > 0) & ~on].tolist())
    print(
        f"\nbraking in loaded travel {e_loaded / 1e3:.0f} kJ, of it forward {e_forward / 1e3:.0f} kJ,"
        f" under RegenEnable {e_covered / 1e3:.0f} kJ ({100 * coverage:.1f} % of forward);"
        f" {toggles} toggles over {cycles} cycles; forward braking missed by reason {dict(missed)}"
    )
