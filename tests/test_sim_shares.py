"""Time shares of the phases (paper: 11.62 % loading, 7.86 % unloading) and label noise."""

from __future__ import annotations

import numpy as np
import pytest

from can_gateway.core.signals import Phase
from can_gateway.sim import DRIVER_PROFILES, simulate


@pytest.mark.parametrize("seed", [7, 2026])
def test_phase_shares_over_100_cycles_in_the_acceptance_ranges(seed: int) -> None:
    result = simulate(100, seed=seed)
    shares = result.phase_shares()
    assert 0.08 <= shares["loading"] <= 0.16
    assert 0.05 <= shares["unloading"] <= 0.11
    # close to the paper's figures, not just inside the band
    assert abs(shares["loading"] - 0.116) < 0.02 and abs(shares["unloading"] - 0.079) < 0.015
    # a Y cycle of a 10 t loader lasts about half a minute
    assert 25 < result.duration_s / 100 < 55


@pytest.mark.parametrize("driver", DRIVER_PROFILES)
def test_every_profile_loads_and_unloads_every_cycle(driver: str) -> None:
    result = simulate(6, seed=1, drivers=[driver])
    for info in result.cycles_info:
        labels = result.phase_clean[info.start : info.end]
        assert np.any(labels == Phase.LOADING) and np.any(labels == Phase.UNLOADING)
    shares = result.phase_shares()
    assert 0.05 < shares["loading"] < 0.22 and 0.03 < shares["unloading"] < 0.16


@pytest.mark.parametrize("share", [0.0, 0.01, 0.05, 0.2])
def test_label_noise_share_is_the_requested_one(share: float) -> None:
    noisy = simulate(4, seed=9, label_noise=share)
    clean = simulate(4, seed=9)
    wrong = np.mean(noisy.phase != noisy.phase_clean)
    assert wrong == pytest.approx(share, abs=0.5 / len(noisy.t) + 1e-12)
    # label noise touches only the labels
    np.testing.assert_array_equal(noisy.phase_clean, clean.phase_clean)
    np.testing.assert_array_equal(noisy.signals, clean.signals)
    assert set(np.unique(noisy.phase)) <= {0, 1, 2}
    if share:
        flipped = noisy.phase != noisy.phase_clean
        # spread over the run, and into both other classes
        assert np.ptp(np.flatnonzero(flipped)) > 0.8 * len(noisy.t)
        assert (
            len(
                set(
                    zip(
                        noisy.phase_clean[flipped].tolist(),
                        noisy.phase[flipped].tolist(),
                        strict=True,
                    )
                )
            )
            >= 4
        )
