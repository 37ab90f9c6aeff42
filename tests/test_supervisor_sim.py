"""The supervisor on simulated Y cycles: measured boundary delay, flicker reduction, no L<->U.

The probabilities come from the simulator's labels through a surrogate model that makes
the errors the paper reports (Fig. 7: hesitation at phase boundaries, isolated short
flicker; never loading <-> unloading), so these tests run without a trained model.
"""

from __future__ import annotations

import numpy as np
import pytest

from can_gateway.core.signals import Phase
from can_gateway.core.supervisor import PhaseSupervisor, SupervisorConfig
from can_gateway.sim.simulate import simulate

HESITATION = 3  # samples either side of a boundary where the surrogate may pick the other phase


@pytest.fixture(scope="module")
def labels() -> np.ndarray:
    return simulate(8, 21).phase_clean.astype(np.int64)


def runs(seq: np.ndarray) -> list[tuple[int, int]]:
    """(value, start index) of each run of equal values."""
    starts = np.flatnonzero(np.diff(seq)) + 1
    return [(int(seq[0]), 0)] + [(int(seq[s]), int(s)) for s in starts]


def surrogate(labels: np.ndarray, seed: int) -> np.ndarray:
    """The model's arg-max labels: truth with boundary hesitation and isolated 1-3 sample flicker."""
    rng = np.random.default_rng(seed)
    out = labels.copy()
    n = len(labels)
    boundaries = np.flatnonzero(np.diff(labels)) + 1
    for b in boundaries.tolist():
        for k in range(max(b - HESITATION, 1), min(b + HESITATION, n)):
            if rng.random() < 0.5:
                out[k] = labels[b - 1] if k >= b else labels[b]
    near = np.zeros(n, dtype=bool)
    for edge in boundaries.tolist():
        near[max(edge - 10, 0) : edge + 10] = True
    for start in rng.choice(n, size=n // 100, replace=False):
        length = int(rng.integers(1, 4))
        if near[start : start + length].any():
            continue
        wrong = int(rng.integers(1, 3)) if labels[start] == Phase.TRAVEL else Phase.TRAVEL
        out[start : start + length] = wrong
        near[max(start - 5, 0) : start + length + 5] = True  # keep flickers isolated
    return out


def supervise(argmax: np.ndarray, config: SupervisorConfig) -> np.ndarray:
    """Decision i about sample i (with a lag, made lag_samples later)."""
    rows = []
    for label in argmax:
        p = np.full(3, 0.05)
        p[label] = 0.9
        rows.append(p)
    decided = PhaseSupervisor(config).decide_sequence(np.arange(len(argmax)) * 0.02, rows)
    return np.array([int(d.phase) for d in decided], dtype=np.int64)


@pytest.mark.parametrize("lag", [0, 2])
def test_clean_boundaries_cost_the_documented_delay(labels: np.ndarray, lag: int) -> None:
    # Header: with the filter alone a model at 0.9 enters a work phase one sample late and
    # leaves it on time; the smoother's look-ahead takes the sample back (on top: its lag).
    # (the tuning the header's figures were measured on: weight 1, travel scale 0.5, no minimum)
    config = SupervisorConfig(
        lag_samples=lag, evidence_weight=1.0, travel_self_loop_scale=0.5, min_travel_s=0.02
    )
    supervised = supervise(labels, config)
    truth_runs, sup_runs = runs(labels), runs(supervised)
    assert [v for v, _ in sup_runs] == [v for v, _ in truth_runs]  # known from the start
    delays = [s - t for (_, t), (_, s) in zip(truth_runs, sup_runs, strict=True)]
    for (phase, _), delay in zip(truth_runs[1:], delays[1:], strict=True):
        assert delay == (0 if phase == Phase.TRAVEL or lag else 1)
    print(f"\n{len(delays)} boundaries, delays {sorted(set(delays))} samples")


def test_hesitation_and_flicker_are_reduced_without_missing_a_phase(labels: np.ndarray) -> None:
    config = SupervisorConfig()
    argmax = surrogate(labels, seed=5)
    supervised = supervise(argmax, config)
    truth_runs, raw_runs, sup_runs = runs(labels), runs(argmax), runs(supervised)
    assert len(raw_runs) > 2 * len(truth_runs)  # the surrogate really flickers
    # At the shipped weight and lag the decoder removes nearly all of the 1-3 sample
    # flicker (48 runs for 35 true ones here, from 364 raw; at weight 1 and lag 2 it
    # left 188) and still finds every true phase near its start, within the hesitation.
    assert len(sup_runs) < 1.5 * len(truth_runs)
    starts = {(v, s) for v, s in sup_runs}
    for phase, start in truth_runs[1:]:
        window = range(-HESITATION - 1, HESITATION + 2)
        assert any((phase, start + d) in starts for d in window)
    raw_acc = float(np.mean(argmax == labels))
    sup_acc = float(np.mean(supervised == labels))
    assert sup_acc > raw_acc
    known = supervised[supervised != Phase.UNKNOWN]
    pairs = set(zip(known[:-1].tolist(), known[1:].tolist(), strict=True))
    assert (Phase.LOADING, Phase.UNLOADING) not in pairs
    assert (Phase.UNLOADING, Phase.LOADING) not in pairs
    print(
        f"\nraw runs {len(raw_runs)} vs truth {len(truth_runs)} vs supervised {len(sup_runs)};"
        f" accuracy raw {raw_acc:.4f} supervised {sup_acc:.4f}"
    )
