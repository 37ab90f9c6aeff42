"""The review page in a real browser (the system's headless Chromium, driven by Playwright):
one machine hour loads in <= 3 s; a boundary dragged by 2 s and one segment's phase changed
with mouse and keyboard export as exactly those two changes; no edit exports the labels
unchanged; undo, split and merge; decimation keeps every extreme; a screenshot is kept."""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib.image as mpimg
import numpy as np
import pytest
import review_fixtures
from review_fixtures import Recording

from can_gateway.analysis.labels import Labels, read_labels

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None
)
if CHROMIUM is None:
    pytest.skip("needs chromium (Debian package)", allow_module_level=True)

from playwright.sync_api import Browser, Page, ViewportSize, sync_playwright  # noqa: E402

ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
LOAD_LIMIT_MS = 3000.0
VIEWPORT: ViewportSize = {"width": 1400, "height": 900}
ROOT = Path(__file__).resolve().parents[1]
# The docs' screenshot (docs/img/review.png) is rewritten only on request, not by every run.
DOCS_SHOT = os.environ.get("CAN_GATEWAY_DOCS_SCREENSHOT") == "1"
TRAVEL, LOADING, UNLOADING = 0, 1, 2


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


# review_fixtures' module-scoped recordings, under the names the tests ask for
hour = review_fixtures.hour
small = review_fixtures.small


@contextlib.contextmanager
def _open(browser: Browser, page_path: Path) -> Iterator[tuple[Page, list[str], float, float]]:
    """A fresh page of `page_path`, closed after the block: the page, its console messages and
    page errors, the wall time from navigation to window.reviewReady, and the page's own
    (performance.now())."""
    page = browser.new_page(viewport=VIEWPORT, accept_downloads=True)
    try:
        messages: list[str] = []
        page.on("console", lambda m: messages.append(f"{m.type}: {m.text}"))
        page.on("pageerror", lambda e: messages.append(f"pageerror: {e}"))
        t0 = time.monotonic()
        page.goto(page_path.as_uri())
        page.wait_for_function("window.reviewReady === true", timeout=60_000)
        wall_ms = 1000 * (time.monotonic() - t0)
        yield page, messages, wall_ms, float(page.evaluate("window.reviewReadyMs"))
    finally:
        page.close()


def _export(page: Page, directory: Path, name: str = "exported.csv") -> Path:
    with page.expect_download() as download:
        page.click("#b-export")
    path = directory / name
    download.value.save_as(path)
    return path


def _drag(page: Page, t_from: float, t_to: float) -> None:
    """Drag in the labels band with the mouse from time t_from to t_to."""
    x0, x1 = page.evaluate(
        "t => [window.review.timeToX(t[0]), window.review.timeToX(t[1])]", [t_from, t_to]
    )
    y = page.evaluate("window.review.labelsY()")
    page.mouse.move(x0, y)
    page.mouse.down()
    page.mouse.move(x1, y, steps=8)
    page.mouse.up()


def _click(page: Page, t: float) -> None:
    x = page.evaluate("t => window.review.timeToX(t)", t)
    page.mouse.click(x, page.evaluate("window.review.labelsY()"))


def _view(page: Page, a: float, b: float) -> None:
    page.evaluate("v => window.review.setView(v[0], v[1])", [a, b])


def _same(a: Labels, b: Labels) -> bool:
    return (
        np.array_equal(a.start, b.start)
        and np.array_equal(a.end, b.end)
        and np.array_equal(a.phase, b.phase)
    )


def _pick(labels: Labels) -> tuple[int, int]:
    """k: a boundary between two long segments that touch, in the log's middle; j: a travel
    segment of at least 6 s well after it (not next to either)."""
    n = len(labels)
    length = labels.end - labels.start
    k = next(
        i
        for i in range(n // 2, n - 1)
        if labels.end[i] == labels.start[i + 1] and length[i] > 6 and length[i + 1] > 6
    )
    j = next(i for i in range(k + 3, n) if labels.phase[i] == TRAVEL and length[i] > 6)
    return k, j


def test_one_machine_hour_loads_within_3_s(browser: Browser, hour: Recording) -> None:
    with _open(browser, hour.page) as (page, messages, wall_ms, ready_ms):
        print(
            f"\none machine hour ({hour.review.samples.t.size} samples, "
            f"{hour.page_bytes / 1e6:.2f} MB): ready {ready_ms:.0f} ms after navigation "
            f"(page clock), {wall_ms:.0f} ms wall"
        )
        assert ready_ms <= LOAD_LIMIT_MS
        assert messages == []
        assert page.evaluate("window.review.samples") == hour.review.samples.t.size
        assert page.evaluate("window.review.disagreements") == len(hour.review.disagreements)


def test_the_whole_hour_is_decimated_to_its_extremes_per_pixel(
    browser: Browser, hour: Recording
) -> None:
    with _open(browser, hour.page) as (page, _, _, _):
        samples = hour.review.samples
        for k, name in enumerate(("BucketCylPressureDiff", "VehicleSpeed", "DirectionSelector")):
            shown: dict[str, Any] = page.evaluate("k => window.review.shown(k)", k)
            assert shown["points"] <= 2 * shown["columns"] + 2  # decimated...
            y = samples.signal(name).astype(np.float32)
            assert shown["min"] == np.nanmin(y) and shown["max"] == np.nanmax(y)  # ...no spike lost
        # zoomed in to 4 s, every sample is drawn
        t0 = float(samples.t[50_000])
        _view(page, t0, t0 + 4.0)
        shown = page.evaluate("window.review.shown(0)")
        assert 200 <= shown["points"] <= 204


def test_a_dragged_boundary_and_a_changed_phase_are_the_only_changes_exported(
    browser: Browser, hour: Recording, tmp_path: Path
) -> None:
    before = read_labels(hour.labels)
    k, j = _pick(before)
    with _open(browser, hour.page) as (page, messages, _, _):
        b = float(before.end[k])
        _view(page, b - 4.0, b + 6.0)  # ~100 px a second: a pixel is less than a sample
        _drag(page, b, b + 2.0)
        mid = float(before.start[j] + before.end[j]) / 2
        _view(page, float(before.start[j]) - 2, float(before.end[j]) + 2)
        _click(page, mid)
        page.keyboard.press("u")
        exported = _export(page, tmp_path)
        # the artefact: the edited page at the longest disagreement, a couple of cycles wide
        page.evaluate("window.review.jumpTo(0)")
        d = hour.review.disagreements[0]
        _view(page, d.start - 50, d.end + 50)
        shot = tmp_path / "review.png"
        page.screenshot(path=str(shot))
        if DOCS_SHOT:
            page.screenshot(path=str(ROOT / "docs" / "img" / "review.png"))
        print(f"\nscreenshot: {shot}")
        assert messages == []
    assert exported.read_text(encoding="utf-8").splitlines()[0] == "start,end,phase"
    after = read_labels(exported)
    assert len(after) == len(before)
    # change 1: the boundary between k and k+1 is 2 s later (snapped to the 50 Hz samples)
    assert after.end[k] == after.start[k + 1]
    assert abs((after.end[k] - before.end[k]) - 2.0) < 1e-5
    # change 2: segment j is unloading
    assert before.phase[j] == TRAVEL and after.phase[j] == UNLOADING
    # and nothing else, bit for bit
    keep = np.ones(len(before), dtype=bool)
    assert np.array_equal(np.delete(after.start, k + 1), np.delete(before.start, k + 1))
    assert np.array_equal(np.delete(after.end, k), np.delete(before.end, k))
    keep[j] = False
    assert np.array_equal(after.phase[keep], before.phase[keep])
    # the screenshot shows the plots and bands: the labels' travel green, the signals
    pixels = mpimg.imread(shot)
    assert pixels.shape[:2] == (VIEWPORT["height"], VIEWPORT["width"])
    green = (np.abs(pixels[..., 0] - 0x4C / 255) < 0.03) & (
        np.abs(pixels[..., 1] - 0x9F / 255) < 0.03
    )
    assert green.sum() > 20_000


def test_export_without_edits_is_the_labels_read(
    browser: Browser, hour: Recording, tmp_path: Path
) -> None:
    with _open(browser, hour.page) as (page, messages, _, _):
        exported = _export(page, tmp_path)
        assert messages == []
    assert _same(read_labels(exported), read_labels(hour.labels))


def test_a_rows_file_round_trips_to_the_same_label_at_every_sample(
    browser: Browser, small: Recording, tmp_path: Path
) -> None:
    """truth.csv-style rows (one per sample) become their runs on the page, and the export
    labels every sample as the rows did."""
    from can_gateway.analysis.review import build_review, write_review_page

    segments = read_labels(small.labels)
    rows = tmp_path / "rows.csv"
    names = ("travel", "loading", "unloading")
    rows.write_text(
        "t,phase\n"
        + "".join(
            f"{t:.6f},{names[p]}\n" for t, p in zip(small.t, segments.at(small.t), strict=True)
        )
    )
    page_path = tmp_path / "rows.html"
    write_review_page(page_path, build_review(small.log, labels=rows))
    with _open(browser, page_path) as (page, _, _, _):
        exported = _export(page, tmp_path)
    back = read_labels(exported)
    assert len(back) == len(segments)
    assert np.array_equal(back.at(small.t), read_labels(rows).at(small.t))


def test_times_of_full_float64_precision_round_trip_bit_for_bit(
    browser: Browser, small: Recording, tmp_path: Path
) -> None:
    """Boundaries that are not on the 50 Hz grid and need all 17 digits (an editor's, or
    another tool's) come back as the very same float64 values."""
    from can_gateway.analysis.review import build_review, write_review_page

    segments = read_labels(small.labels)
    rng = np.random.default_rng(5)
    cuts = np.concatenate(([segments.start[0]], segments.end))
    cuts[1:-1] += rng.uniform(-0.004, 0.004, len(cuts) - 2)  # between two samples
    odd = tmp_path / "odd.csv"
    names = ("travel", "loading", "unloading")
    odd.write_text(
        "start,end,phase\n"
        + "".join(
            f"{float(a)!r},{float(b)!r},{names[p]}\n"
            for a, b, p in zip(cuts[:-1], cuts[1:], segments.phase, strict=True)
        )
    )
    written = read_labels(odd)
    assert len({len(repr(x)) for x in written.start}) > 1  # not all of one short form
    page_path = tmp_path / "odd.html"
    write_review_page(page_path, build_review(small.log, labels=odd))
    with _open(browser, page_path) as (page, _, _, _):
        exported = _export(page, tmp_path)
    assert _same(read_labels(exported), written)


def test_split_merge_and_undo_with_the_keyboard(
    browser: Browser, small: Recording, tmp_path: Path
) -> None:
    before = read_labels(small.labels)
    k = int(np.argmax((before.end - before.start)[:-1]))  # the longest segment but the last
    s, e = float(before.start[k]), float(before.end[k])
    with _open(browser, small.page) as (page, messages, _, _):
        _view(page, s - 1, e + 1)
        # split at the cursor (the middle of segment k), then give the right half another phase
        x = page.evaluate("t => window.review.timeToX(t)", (s + e) / 2)
        page.mouse.move(x, page.evaluate("window.review.labelsY()"))
        page.keyboard.press("s")
        page.keyboard.press("2" if before.phase[k] != LOADING else "1")
        split = read_labels(_export(page, tmp_path, "split.csv"))
        assert len(split) == len(before) + 1
        assert split.end[k] == split.start[k + 1] and s < split.end[k] < e
        assert split.phase[k] == before.phase[k] != split.phase[k + 1]
        # undo twice: back to the labels read; merge k with its next: one segment fewer
        page.keyboard.press("Control+z")
        page.keyboard.press("Control+z")
        assert _same(read_labels(_export(page, tmp_path, "undone.csv")), before)
        _click(page, (s + e) / 2)
        page.keyboard.press("m")
        merged = read_labels(_export(page, tmp_path, "merged.csv"))
        assert len(merged) == len(before) - 1
        assert merged.start[k] == before.start[k] and merged.end[k] == before.end[k + 1]
        assert merged.phase[k] == before.phase[k]
        # a drag undone is no change at all
        page.keyboard.press("Control+z")
        _drag(page, e, e + 1.0)
        page.keyboard.press("Control+z")
        assert _same(read_labels(_export(page, tmp_path, "drag-undone.csv")), before)
        assert messages == []


def test_wheel_and_drag_select_zoom_every_plot_and_band_together(
    browser: Browser, small: Recording
) -> None:
    with _open(browser, small.page) as (page, messages, _, _):
        full = page.evaluate("window.review.view()")
        r = page.evaluate("window.review.plotRect(1)")
        y = r["top"] + r["height"] / 2
        page.mouse.move(r["left"] + r["width"] / 2, y)
        page.mouse.wheel(0, -100)  # wheel up: zoom in around the mouse
        page.wait_for_function(
            f"window.review.view()[1] - window.review.view()[0] < {full[1] - full[0]}"
        )
        zoomed = page.evaluate("window.review.view()")
        assert zoomed[1] - zoomed[0] == pytest.approx(0.8 * (full[1] - full[0]), rel=1e-6)
        # drag across plot 1 from a quarter to three quarters of its width
        a, b = r["left"] + r["width"] / 4, r["left"] + 3 * r["width"] / 4
        t_a = zoomed[0] + (zoomed[1] - zoomed[0]) / 4
        t_b = zoomed[0] + 3 * (zoomed[1] - zoomed[0]) / 4
        page.mouse.move(a, y)
        page.mouse.down()
        page.mouse.move(b, y, steps=6)
        page.mouse.up()
        view = page.evaluate("window.review.view()")
        width = zoomed[1] - zoomed[0]
        assert view[0] == pytest.approx(t_a, abs=width / 200)
        assert view[1] == pytest.approx(t_b, abs=width / 200)
        # every plot shows the same range as the bands
        for scale in page.evaluate("window.review.scales()"):
            assert scale == pytest.approx(view, abs=1e-6)
        page.dblclick("#plots .u-over >> nth=0")
        assert page.evaluate("window.review.view()") == pytest.approx(full)
        assert messages == []
