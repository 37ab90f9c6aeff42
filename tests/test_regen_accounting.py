"""Recovered-energy accounting on live data: in the decisions, in the command frames."""

from __future__ import annotations

import json

import cantools
import numpy as np
import pytest

from can_gateway.adapters.logfile import read_frames
from can_gateway.cli import main
from can_gateway.core import e2e
from can_gateway.core.energy import PAPER_MACHINE
from can_gateway.paths import default_dbc, default_model
from can_gateway.sim import read_truth_csv

pytestmark = pytest.mark.skipif(not default_model().exists(), reason="no shipped model")


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    d = tmp_path_factory.mktemp("regen")
    assert (
        main(["simulate", "--out", str(d), "--cycles", "6", "--seed", "5", "--site", "paved"]) == 0
    )
    out, tx = d / "decisions.jsonl", d / "tx.log"
    assert (
        main(["replay", str(d / "bus.log"), "--out", str(out), "--tx-log", str(tx), "--quiet"]) == 0
    )
    decisions = [json.loads(line) for line in out.read_text().splitlines()]
    return d, decisions, list(read_frames(tx))


# The ticks before the gateway's J1939 claim stands (250 ms after its Address Claimed at the
# first tick) are decided and send no command: the frames are those of the later decisions.
CLAIM_TICKS = 13


def test_energy_grows_only_while_regenerating_and_resets_at_loading(replayed) -> None:
    _, decisions, _ = replayed
    energy = np.array([x["recovered_kj"] for x in decisions])
    regen = np.array([x["regen"] for x in decisions])
    phase = [x["phase"] for x in decisions]
    assert regen.any(), "no regeneration in six loaded cycles on paved ground"
    assert energy.max() > 1.0
    step = np.diff(energy)
    for i in np.flatnonzero(step > 1e-9):
        assert regen[i + 1], f"energy grew at sample {i + 1} without regeneration"
    for i in np.flatnonzero(step < -1e-9):
        # A cycle closes when loading starts again: the only time the estimate drops, to 0.
        assert phase[i + 1] == "loading" and phase[i] != "loading"
        assert energy[i + 1] == 0.0


def test_energy_per_cycle_is_bounded_by_kinetic_energy_times_chain(replayed) -> None:
    # The strategy regenerates in any travel braking (forward and reverse): a cycle's estimate
    # is bounded by the kinetic energy its stops shed (loaded mass: an upper bound) x chain.
    d, decisions, _ = replayed
    t, _, signals = read_truth_csv(d / "truth.csv")
    v = np.abs(signals[:, 1]) / 3.6
    kinetic = 0.5 * PAPER_MACHINE.loaded_mass_kg * v**2
    shed = np.concatenate([[0.0], np.cumsum(np.maximum(-np.diff(kinetic), 0.0))])
    chain = PAPER_MACHINE.regen_chain_efficiency
    energy = np.array([x["recovered_kj"] for x in decisions])
    dt = np.array([x["t"] for x in decisions])
    starts = [0, *(np.flatnonzero(np.diff(energy) < -1e-9) + 1).tolist()]  # reset at loading
    for a, b in zip(starts, [*starts[1:], len(energy)], strict=True):
        lo, hi = np.searchsorted(t, [dt[a], dt[b - 1]])
        bound_kj = (shed[min(hi, len(shed) - 1)] - shed[lo]) * chain / 1e3
        assert energy[a:b].max() <= bound_kj + 1e-6, (dt[a], energy[a:b].max(), bound_kj)
    # and the estimate is no trivial zero: some cycle reaches a tenth of one stop at top speed
    one_stop_kj = kinetic.max() * chain / 1e3
    assert energy.max() > one_stop_kj * 0.1


def test_command_frames_carry_the_cycle_estimate(replayed) -> None:
    _, decisions, frames = replayed
    message = cantools.database.load_file(str(default_dbc())).get_message_by_name("GW_PhaseCommand")
    sent = [
        message.decode(f.data, decode_choices=False)["RecoveredEnergyCycle"]
        for f in frames
        if f.can_id & 0x3FFFF00 == message.frame_id & 0x3FFFF00  # not the TSC1 frames
    ]
    expected = [min(250, round(x["recovered_kj"])) for x in decisions[CLAIM_TICKS:]]
    assert all(x["recovered_kj"] == 0.0 for x in decisions[:CLAIM_TICKS])
    assert len(sent) == len(expected)
    assert sent == expected
    assert max(sent) >= 1


def test_tsc1_override_only_while_regenerating_in_a_known_phase(replayed) -> None:
    """Issue 19 acceptance: TSC1 on the replay's --tx-log, decoded with the shipped DBC."""
    _, decisions, frames = replayed
    db = cantools.database.load_file(str(default_dbc()))
    tsc1 = db.get_message_by_name("TSC1")
    engine = [f for f in frames if (f.can_id >> 8) & 0x3FFFF == 0x00]  # PGN 0 to the engine 0x00
    assert len(engine) == len(decisions) - CLAIM_TICKS
    decisions = decisions[CLAIM_TICKS:]
    assert {f.can_id for f in engine} == {0x0C000080}
    values = [tsc1.decode(f.data, decode_choices=False) for f in engine]
    counters = [f.data[7] & 0x0F for f in engine]
    assert all((b - a) % 8 == 1 for a, b in zip(counters, counters[1:], strict=False))
    assert all(e2e.j1939_71_ok(f.can_id, f.data) for f in engine)
    active = [v["EngOverrideCtrlMode"] == 1 for v in values]
    assert any(active)
    for on, d in zip(active, decisions, strict=True):
        assert on == (d["regen"] and d["phase"] != "unknown" and d["fault"] is None)
    speeds = [v["EngRqedSpeed_SpeedLimit"] for v, on in zip(values, active, strict=True) if on]
    assert min(speeds) >= 1800.0 and max(speeds) <= 2300.0
    assert max(speeds) > 1800.0  # braking beyond the sinks raised the request somewhere
    assert all(
        v["EngRqedSpeed_SpeedLimit"] == 0 for v, on in zip(values, active, strict=True) if not on
    )
