"""A tiny synthetic stand-in for `can_gateway.sim.simulate`, for the training tests only.

Same result fields as the real simulator (t, signals in INPUT_SIGNALS order,
phase, phase_clean, cycle, driver), crude but phase-dependent signals, so
tests of splitting, training and export do not depend on the simulator's
speed or tuning.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

DRIVER_PROFILES = ("experienced", "aggressive", "untuned", "senior", "novice")

# (phase, direction, speed km/h, bucket dp, drive dp, boom dp, mean seconds)
_SEGMENTS = (
    (0, 1, 8.0, 20.0, 60.0, 30.0, 4.0),  # approach heap
    (1, 1, 1.5, 160.0, 220.0, 90.0, 3.0),  # dig
    (0, 2, -6.0, 60.0, 80.0, 70.0, 3.0),  # reverse out
    (0, 1, 7.0, 60.0, 70.0, 140.0, 4.0),  # to truck, lifting
    (2, 0, 0.3, -40.0, 10.0, 120.0, 2.0),  # dump
    (0, 2, -6.0, 10.0, 60.0, 40.0, 3.0),  # back off
)


@dataclass
class StandInResult:
    t: np.ndarray
    signals: np.ndarray
    phase: np.ndarray
    phase_clean: np.ndarray
    cycle: np.ndarray
    driver: np.ndarray
    cycles_info: list[dict[str, Any]] = field(default_factory=list)


def simulate(
    cycles: int, seed: int, *, drivers: Any = None, material: Any = None, label_noise: float = 0.0
) -> StandInResult:
    rng = np.random.default_rng(seed)
    names = tuple(drivers) if drivers else DRIVER_PROFILES
    rows, phases, cyc, drv = [], [], [], []
    for c in range(cycles):
        d = DRIVER_PROFILES.index(names[c % len(names)])
        for phase, direction, speed, bucket, drive, boom, secs in _SEGMENTS:
            n = max(10, int(rng.normal(secs, 0.3 * secs) * 50))
            base = np.array([bucket, speed, direction, drive, boom], dtype=np.float64)
            seg = np.tile(base, (n, 1))
            noise = rng.normal(0.0, 1.0, (n, 5)) * np.array([8.0, 0.4, 0.0, 10.0, 6.0])
            seg = seg + noise
            rows.append(seg)
            phases.append(np.full(n, phase, dtype=np.int8))
            cyc.append(np.full(n, c, dtype=np.int32))
            drv.append(np.full(n, d, dtype=np.int8))
    signals = np.concatenate(rows)
    phase_clean = np.concatenate(phases)
    phase = phase_clean.copy()
    if label_noise > 0:
        flip = rng.random(len(phase)) < label_noise
        phase[flip] = rng.integers(0, 3, flip.sum())
    t = np.arange(len(signals)) * 0.02
    return StandInResult(t, signals, phase, phase_clean, np.concatenate(cyc), np.concatenate(drv))
