"""Invariants of simulate() over its whole argument space (hypothesis, few but wide examples)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from can_gateway.core.signals import Phase
from can_gateway.sim import DRIVER_PROFILES, simulate
from can_gateway.sim.sensors import dbc_limits

LIMITS = dbc_limits()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cycles=st.integers(1, 3),
    seed=st.integers(0, 2**32 - 1),
    drivers=st.none() | st.lists(st.sampled_from(DRIVER_PROFILES), min_size=1, max_size=3),
    material=st.sampled_from([None, "dry", "wet"]),
    site=st.sampled_from([None, "paved", "gravel", "soft"]),
    distance=st.none() | st.floats(4.0, 60.0),
    angle=st.none() | st.floats(10.0, 120.0),
    noise=st.sampled_from([0.0, 0.03]),
)
def test_every_run_is_well_formed(
    cycles, seed, drivers, material, site, distance, angle, noise
) -> None:
    r = simulate(
        cycles,
        seed,
        drivers=drivers,
        material=material,
        site=site,
        distance_m=distance,
        angle_deg=angle,
        label_noise=noise,
    )
    n = len(r.t)
    assert n > 15 * 50 * cycles  # a Y cycle takes well over 15 s
    assert np.all(np.isfinite(r.signals)) and all(np.all(np.isfinite(v)) for v in r.state.values())
    for i, limits in enumerate(LIMITS.values()):
        assert limits.minimum <= r.signals[:, i].min() and r.signals[:, i].max() <= limits.maximum
    assert len(r.cycles_info) == cycles and r.cycles_info[-1].end == n
    for info in r.cycles_info:
        labels = r.phase_clean[info.start : info.end]
        # each cycle loads and unloads; loading always comes in the heap with the bucket low
        assert np.any(labels == Phase.LOADING) and np.any(labels == Phase.UNLOADING)
        if drivers:
            assert info.driver in drivers
    loading = r.phase_clean == Phase.LOADING
    unloading = r.phase_clean == Phase.UNLOADING
    assert (
        r.state["boom_height_m"][loading].max() < 1.6
        and r.state["boom_height_m"][unloading].min() > 2.5
    )
    assert np.all(r.state["payload_kg"] >= 0) and np.all(r.state["brake_power_w"] >= 0)
    assert np.all(np.abs(r.state["traction_force_n"]) <= 0.66 * r.state["mass_kg"] * 9.81 + 1.0)
    # a sample's velocity never jumps (the machine has inertia)
    assert np.abs(np.diff(r.state["velocity_mps"])).max() < 0.2
