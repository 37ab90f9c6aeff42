"""review: the page of one machine hour is small enough and carries the data unchanged; the
disagreements, runs and joined labels are right; bad input is one clear line (the labels
check is evaluate's); writing the page never imports torch."""

from __future__ import annotations

import base64
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import review_fixtures
from review_fixtures import HOUR_SAMPLES, Recording

from can_gateway.analysis.labels import Labels, LabelsError, read_labels
from can_gateway.analysis.review import (
    NO_PHASE,
    PHASE_NAMES,
    build_review,
    disagreements,
    join_touching,
    page_html,
    runs,
    sample_index,
)
from can_gateway.cli import main
from can_gateway.core.signals import INPUT_SIGNALS, SAMPLE_PERIOD_S

MAX_PAGE_BYTES = 15_000_000
TRAVEL, LOADING, UNLOADING, UNKNOWN = 0, 1, 2, 3


# review_fixtures' module-scoped recordings, under the names the tests ask for
hour = review_fixtures.hour
small = review_fixtures.small


def _page_data(page: str) -> dict:
    m = re.search(r'<script type="application/json" id="review-data">(.*?)</script>', page, re.S)
    assert m is not None
    return json.loads(m.group(1).replace("<\\/", "</"))


def _decode(b64: str, dtype: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype=dtype)


def test_one_machine_hour_is_a_page_of_at_most_15_mb(hour: Recording) -> None:
    samples = hour.review.samples
    assert len(samples) >= HOUR_SAMPLES
    assert hour.page_bytes == hour.page.stat().st_size <= MAX_PAGE_BYTES
    print(f"\none machine hour ({len(samples)} samples): page {hour.page_bytes / 1e6:.2f} MB")


def test_the_page_carries_every_sample_and_label_unchanged(hour: Recording) -> None:
    page = hour.page.read_text(encoding="utf-8")
    data = _page_data(page)
    samples = hour.review.samples
    # every sample, at full resolution: decimation is the page's business, at display time
    assert np.array_equal(_decode(data["t"], "<f8"), samples.t)
    assert [s["name"] for s in data["signals"]] == list(INPUT_SIGNALS)
    for s in data["signals"]:
        y = _decode(s["data"], "<f4")
        expected = samples.signal(s["name"]).astype(np.float32)
        assert np.array_equal(y, expected, equal_nan=True)
    # labels as float64 JSON numbers: the very values the file holds
    read = read_labels(hour.labels)
    assert np.array_equal(data["labels"]["start"], read.start)
    assert np.array_equal(data["labels"]["end"], read.end)
    assert np.array_equal(data["labels"]["phase"], read.phase)
    # the model's phases as runs that expand back to one code per sample
    model = hour.review.model
    assert model is not None
    for key, codes in (("supervised", model.supervised), ("raw", model.raw)):
        first, code = data["model"][key]["first"], data["model"][key]["code"]
        lengths = np.diff([*first, len(samples)])
        assert np.array_equal(np.repeat(code, lengths), codes)
    # a decision about every sample but the last few (the model's look-ahead, if it has one)
    missing = np.flatnonzero(model.supervised == NO_PHASE)
    assert len(missing) <= 50 and np.array_equal(
        missing, np.arange(len(samples) - len(missing), len(samples))
    )
    # self-contained: no script, style or image fetched from anywhere
    assert re.search(r"<link|<script[^>]+src=|<img|@import", page) is None
    assert "uPlot" in page and "Export labels" in page


def test_disagreements_are_the_label_model_differences_longest_first(hour: Recording) -> None:
    review = hour.review
    assert review.model is not None and review.labels is not None
    found = review.disagreements
    assert found, "a model is never perfect on an hour"
    durations = [d.duration for d in found]
    assert durations == sorted(durations, reverse=True)
    # together they are exactly the labelled samples whose supervised phase differs
    t = review.samples.t
    label = review.labels.at(t)
    decided = review.model.supervised != NO_PHASE
    differs = int(np.sum((label >= 0) & decided & (review.model.supervised != label)))
    covered = sum(round(d.duration / SAMPLE_PERIOD_S) for d in found)
    assert covered == differs
    for d in found[:20]:
        inside = (t > d.start) & (t < d.end)
        assert (label[inside] == d.label).all()
        assert (review.model.supervised[inside] == d.phase).all()
        assert d.label != d.phase


def test_disagreements_of_a_made_up_case() -> None:
    t = 100.0 + SAMPLE_PERIOD_S * np.arange(10)
    h = SAMPLE_PERIOD_S / 2
    labels = Labels(
        np.array([t[0] - h, t[5] - h]), np.array([t[5] - h, t[9] + h]), np.array([0, 1])
    )
    supervised = np.array([0, 1, 1, 0, 3, 1, 1, 0, 0, 0])
    found = disagreements(t, labels, supervised)
    got = [(round(d.start, 6), round(d.end, 6), d.label, d.phase) for d in found]
    assert got == [
        (round(t[7] - h, 6), round(t[9] + h, 6), LOADING, TRAVEL),  # 3 samples
        (round(t[1] - h, 6), round(t[2] + h, 6), TRAVEL, LOADING),  # 2 samples
        (round(t[4] - h, 6), round(t[4] + h, 6), TRAVEL, UNKNOWN),  # 1 sample, unknown counts
    ]
    # a sample without a decision is no disagreement
    supervised[7:] = NO_PHASE
    assert [d.phase for d in disagreements(t, labels, supervised)] == [LOADING, UNKNOWN]
    assert PHASE_NAMES[UNKNOWN] == "unknown"


def test_runs_break_on_a_change_and_on_a_gap_in_the_samples() -> None:
    t = np.array([0.0, 0.02, 0.04, 0.06, 1.0, 1.02])
    first, code = runs(t, np.array([1, 1, 2, 2, 2, 2]))
    assert first.tolist() == [0, 2, 4] and code.tolist() == [1, 2, 2]
    assert sample_index(t, np.array([0.021, 0.5, 1.02, -3.0])).tolist() == [1, -1, 5, -1]


def test_touching_segments_of_one_phase_are_joined(tmp_path: Path) -> None:
    rows = tmp_path / "rows.csv"
    t = 50.0 + SAMPLE_PERIOD_S * np.arange(8)
    names = ["travel"] * 3 + ["loading"] * 2 + ["travel"] * 3
    rows.write_text("t,phase\n" + "".join(f"{a:.2f},{p}\n" for a, p in zip(t, names, strict=True)))
    read = read_labels(rows)
    joined = join_touching(read)
    assert len(read) == 8 and len(joined) == 3
    assert joined.phase.tolist() == [0, 1, 0]
    assert np.array_equal(joined.at(t), read.at(t))  # the same label at every instant
    gap = Labels(np.array([0.0, 2.0]), np.array([1.0, 3.0]), np.array([0, 0]))
    assert len(join_touching(gap)) == 2  # a gap between stays a gap


def test_labels_of_another_log_are_evaluates_error(
    small: Recording, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    read = read_labels(small.labels)
    shifted = tmp_path / "other.csv"
    day = 86_400.0
    shifted.write_text(
        "start,end,phase\n"
        + "".join(
            f"{s + day:.6f},{e + day:.6f},{['travel', 'loading', 'unloading'][p]}\n"
            for s, e, p in zip(read.start, read.end, read.phase, strict=True)
        )
    )
    out = tmp_path / "review.html"
    assert main(["review", str(small.log), "--labels", str(shifted), "--out", str(out)]) == 2
    review_err = capsys.readouterr().err.strip()
    assert main(["evaluate", "--log", str(small.log), "--labels", str(shifted)]) == 2
    evaluate_err = capsys.readouterr().err.strip()
    assert review_err.startswith("can-gateway review: error: ")
    assert evaluate_err.startswith("can-gateway evaluate: error: ")
    # the same check (Labels.check_within): the same sentence; the log's span is its samples'
    # for review, its decisions' for evaluate (a model with a look-ahead shifts them a little)
    message = review_err.removeprefix("can-gateway review: error: ")
    log_span = r"spans t=[0-9.]+\.\.[0-9.]+ s: times"
    assert re.sub(log_span, "", message) == re.sub(
        log_span, "", evaluate_err.removeprefix("can-gateway evaluate: error: ")
    )
    samples = build_review(small.log).samples
    assert f"spans t={samples.t[0]:.3f}..{samples.t[-1]:.3f} s: times" in message
    assert "times outside the log" in message and "\n" not in message
    assert not out.exists()
    with pytest.raises(LabelsError, match="times outside the log"):
        build_review(small.log, labels=shifted)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "start,end,phase\n1700000000.0,1700000001.0,digging\n",
            r"bad\.csv:2: unknown phase 'digging'",
        ),
        ("when,what\n1,2\n", r"bad\.csv:1: header when,what"),
        ("start,end,phase\n1700000001.0,1700000000.0,travel\n", r"bad\.csv:2: segment end"),
    ],
)
def test_a_bad_labels_file_is_one_line_naming_its_line(
    small: Recording, tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    rc = main(["review", str(small.log), "--labels", str(bad), "--out", str(tmp_path / "r.html")])
    err = capsys.readouterr().err
    assert rc == 2 and re.search(expected, err) and err.count("\n") == 1, err


def test_a_missing_log_a_bad_model_and_an_unwritable_page_are_one_line(
    small: Recording, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "r.html")
    assert main(["review", str(tmp_path / "nope.log"), "--out", out]) == 2
    assert "nope.log: no such log file" in capsys.readouterr().err
    assert (
        main(["review", str(small.log), "--model", str(tmp_path / "none.onnx"), "--out", out]) == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("can-gateway review: error: ") and err.count("\n") == 1, err
    assert main(["review", str(small.log), "--out", str(tmp_path / "no" / "dir" / "r.html")]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_a_page_without_model_or_labels(small: Recording, tmp_path: Path) -> None:
    review = build_review(small.log)
    data = _page_data(page_html(review))
    assert data["labels"] is None and data["model"] is None and data["disagreements"] == []
    assert data["samples"] == len(small.t)


def test_writing_the_page_with_a_model_never_imports_torch(
    small: Recording, tmp_path: Path
) -> None:
    out = tmp_path / "review.html"
    code = (
        "import sys\n"
        "sys.modules['torch'] = None  # any 'import torch' now fails\n"
        "from can_gateway.cli import main\n"
        f"rc = main(['review', {str(small.log)!r}, '--labels', {str(small.labels)!r}, "
        f"'--model', 'crdnn_2lstm_w25', '--out', {str(out)!r}])\n"
        "assert rc == 0, rc\n"
        "assert sys.modules['torch'] is None\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "wrote" in run.stdout and "disagreements" in run.stdout
    data = _page_data(out.read_text(encoding="utf-8"))
    assert data["model"]["name"] == "crdnn_2lstm_w25"
