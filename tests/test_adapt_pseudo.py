"""`can-gateway adapt` without labels: pseudo-labels, never a truth file, mixing, refusals."""

from __future__ import annotations

import builtins
import io
import json
import pathlib
from pathlib import Path

import pytest

from tests.test_adapt import _write_sim

pytestmark = pytest.mark.torch


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    pytest.importorskip("torch")
    return _write_sim(tmp_path_factory.mktemp("tiny_pseudo"), 2, seed=5)


def _adapt(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    from can_gateway.cli import main

    rc = main(["adapt", *args, "--quiet"])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_without_labels_it_trains_on_pseudo_labels_and_never_opens_a_file_beside_the_log(
    tmp_path: Path,
    tiny: tuple[Path, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    src, truth = tiny
    here = tmp_path / "recording"
    here.mkdir()
    log = here / "bus.log"
    log.write_bytes(src.read_bytes())
    # A poisoned truth beside the log: every sample "unloading". Read, it would show.
    poisoned = here / "truth.csv"
    lines = truth.read_text().splitlines()
    poisoned.write_text(
        "\n".join([lines[0]] + [",".join([r.split(",")[0], "unloading", *r.split(",")[2:]])
                                for r in lines[1:]]) + "\n"
    )  # fmt: skip
    (here / "labels.csv").write_text(poisoned.read_text())
    opened: list[Path] = []
    real_open, real_path_open = builtins.open, pathlib.Path.open

    def spy_open(file, *a, **kw):  # type: ignore[no-untyped-def]
        if isinstance(file, str | Path):
            opened.append(Path(file).resolve())
        return real_open(file, *a, **kw)

    def spy_path_open(self, *a, **kw):  # type: ignore[no-untyped-def]
        opened.append(Path(self).resolve())
        return real_path_open(self, *a, **kw)

    monkeypatch.setattr(builtins, "open", spy_open)
    monkeypatch.setattr(io, "open", spy_open)
    monkeypatch.setattr(pathlib.Path, "open", spy_path_open)
    out = tmp_path / "model"
    rc, stdout, err = _adapt(["--log", str(log), "--out", str(out), "--epochs", "1"], capsys)
    monkeypatch.undo()
    assert rc == 0, err
    beside = {p for p in opened if p.parent == here.resolve()}
    assert beside == {log.resolve()}, beside  # the log, and nothing else in its folder
    assert "pseudo-labels" in stdout and "samples kept" in stdout and "left out" in stdout
    report = json.loads((out / "adapt_report.json").read_text())
    record = report["logs"][0]
    assert record["labels_file"] is None and record["labels_sha256"] is None
    judged = record["pseudo_labels"]
    assert judged["kept"] > 0 and judged["samples"] == record["samples"]
    per_reason = judged["left_out_per_reason"]
    assert judged["kept"] + sum(sum(v.values()) for v in per_reason.values()) == judged["samples"]
    # trained on every class, not on the poison (which has only unloading)
    train = report["samples_per_class"]["train"]
    assert train["travel"] > train["unloading"] > 0 and train["loading"] > 0
    assert (
        sum(train.values()) + sum(report["samples_per_class"]["validation"].values())
        == (judged["kept"])
    )
    assert report["pseudo_label_rounds"][0]["judged_by"] == "the starting model"


def test_a_labelled_and_an_unlabelled_log_together_hand_labels_win(
    tmp_path: Path, tiny: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    log, truth = tiny
    other, _ = _write_sim(tmp_path / "other", 2, seed=9)
    out = tmp_path / "mixed"
    rc, stdout, err = _adapt(
        ["--log", str(log), "--labels", str(truth), "--log", str(other), "--labels", "-",
         "--out", str(out), "--epochs", "1"],
        capsys,
    )  # fmt: skip
    assert rc == 0, err
    report = json.loads((out / "adapt_report.json").read_text())
    first, second = report["logs"]
    assert first["labels_file"] == "truth.csv" and first["pseudo_labels"] is None
    assert first["unlabelled_samples"] == 0  # the hand labels, every sample: nothing left out
    assert second["labels_file"] is None and second["pseudo_labels"]["kept"] > 0


def test_bad_input_without_labels_is_one_line(
    tmp_path: Path, tiny: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    log, truth = tiny
    out = tmp_path / "never"

    def refused(args: list[str], needle: str) -> None:
        rc, _, err = _adapt([*args, "--out", str(out)], capsys)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and needle in lines[0], err
        assert "Traceback" not in err

    # a log in which the machine never loads or dumps: its first 5 s
    lines = log.read_text().splitlines()
    t0 = float(lines[0].split()[0].strip("()"))
    travel = tmp_path / "travel.log"
    travel.write_text(
        "\n".join(x for x in lines if float(x.split()[0].strip("()")) - t0 < 5.0) + "\n"
    )
    refused(["--log", str(travel)], "finds no Y cycle")
    refused(["--log", str(log), "--log", str(log), "--labels", str(truth)], "'-' for a log")
    refused(["--log", str(log), "--scratch"], "--scratch needs labels for every log")
    refused(["--log", str(log), "--rounds", "0"], "--rounds must be >= 1")
    empty = tmp_path / "empty.log"
    empty.write_text("")
    refused(["--log", str(empty)], "holds no frames")
    assert not out.exists()


def test_nothing_kept_is_a_clear_error(tmp_path: Path, tiny: tuple[Path, Path]) -> None:
    from can_gateway.paths import default_model
    from can_gateway.train.adapt import AdaptError, AdaptOptions, adapt, load_pretrained
    from can_gateway.train.pseudo import SelectionRules

    log, _ = tiny
    options = AdaptOptions(
        out=tmp_path / "m", name="m", epochs=1, progress=False,
        selection=SelectionRules(min_span_s=1e6),  # no span is long enough
    )  # fmt: skip
    with pytest.raises(AdaptError, match="no sample kept as a pseudo-label"):
        adapt([(log, None)], load_pretrained(default_model()), options)
    assert not (tmp_path / "m").exists()
