"""Golden logs: every case's outputs, with each replay path, equal their references byte for byte.

The cases and the command that regenerates the references are tests/golden/golden.py
(`python tests/golden/golden.py --update-refs` prints what changed). A failure here
says which files of which case moved and shows the first changed lines.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))

import golden  # noqa: E402

from can_gateway.paths import default_model  # noqa: E402

pytestmark = pytest.mark.skipif(not default_model().exists(), reason="no shipped model")


@pytest.mark.parametrize("engine", golden.ENGINES)
@pytest.mark.parametrize("case", golden.CASES, ids=lambda c: c.name)
def test_outputs_equal_the_references(case: golden.Case, engine: str, tmp_path: Path) -> None:
    outputs = golden.run_case(case, engine, tmp_path)
    expected = {p.name for p in golden.ref_dir(case).iterdir()}
    assert set(outputs) == expected
    diff = golden.differences(case, outputs)
    assert not diff, "\n".join(["outputs moved from tests/golden/refs:", *diff])


@pytest.mark.parametrize("reader", ["arrays", "frames"])
def test_the_readers_by_their_names_give_the_references(reader: str, tmp_path: Path) -> None:
    """`--reader arrays|frames` as `--engine batch|stream` (the first names, still accepted)."""
    case = golden.CASES[0]
    decisions, tx = tmp_path / "d.jsonl", tmp_path / "tx.log"
    args = case.replay_args("stream", decisions, tx)
    args[args.index("--engine") : args.index("--engine") + 2] = ["--reader", reader]
    code, _, err = golden._cli(args)
    assert code == 0, err
    assert decisions.read_bytes() == (golden.ref_dir(case) / "decisions.jsonl").read_bytes()
    assert tx.read_bytes() == (golden.ref_dir(case) / "tx.log").read_bytes()


def test_the_cases_exercise_what_they_are_for() -> None:
    """The references hold the damage they were made for (a reference of nothing tests nothing)."""
    damaged = (golden.ref_dir(golden.CASES[2]) / "summary.txt").read_text()
    for reason in ("bad_crc", "wrong_length", "unknown_id", "error_frame", "wrong_sequence"):
        assert f"rejected {reason}:" in damaged, reason
    for event in ("clock_jump", "clock_backwards", "bus_fault"):
        assert f": {event} " in damaged, event
    sources = (golden.REFS / "damaged_sources" / "summary.txt").read_text()
    assert "rejected source_address:" in sources
    for case in golden.CASES:
        decisions = (golden.ref_dir(case) / "decisions.jsonl").read_bytes()
        assert decisions.count(b"\n") > 2000, case.name
        assert b'"regen": true' in decisions, case.name  # commands worth comparing
    # the contention case: the gateway claims 0x80, answers, NACKs, loses 0x80 to the lower
    # NAME at +6 s and moves to 0x81; not one command from 0x80 after the loss
    tx = (golden.REFS / "contention" / "tx.log").read_text().splitlines()
    assert tx[0].endswith(" 18EEFF80#00000000001E00A0")  # Address Claimed first
    assert any(" 18E8FF80#01FFFFFF21EEFE00" in line for line in tx)  # NACK of PGN 65262
    assert any(" 1CECFF80#20" in line for line in tx)  # BAM: Software Identification
    assert any(" 18EEFF81#" in line for line in tx)  # the claim of the new address
    lost = next(i for i, line in enumerate(tx) if " 18EEFF81#" in line)
    assert not any(line.split()[2].split("#")[0].endswith("80") for line in tx[lost:]), "from 0x80"
    assert any(" 0CFF2081#" in line for line in tx[lost:])  # commands from 0x81
    summary = (golden.REFS / "contention" / "summary.txt").read_text()
    assert ": j1939_address_lost " in summary and ": j1939_address_changed " in summary
    tx = (golden.REFS / "clean_loaded_forward" / "tx.log").read_text()
    assert " 0C00" not in tx  # TSC1 off there: no PGN 0 frame to the engine
    assert " 0C00" in (golden.REFS / "damaged" / "tx.log").read_text()
