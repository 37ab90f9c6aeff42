"""report.html: self-contained (embedded PNGs that decode), and it renders in headless Chromium
with no console message; the screenshot is kept beside the page."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess

import pytest

pytest.importorskip("matplotlib")

from can_gateway.fleet.report import write_report  # noqa: E402

T0 = 1_700_000_000.0
ROWS = [
    {
        "machine": m,
        "log": f"{m}-{d}.log",
        "status": "ok",
        "travel_s": 2400.0,
        "loading_s": 400.0 + 50 * d,
        "unloading_s": 300.0,
        "unknown_s": 5.0,
        "y_cycles": 70,
        "duration_s": 3600.0,
        "accuracy": 0.97,
        "regen_s": 360.0,
        "fault_input_timeout_s": 30.0 * d,
        "fault_starting_s": 0.5,
    }
    for m in ("L120-01", "L120-02")
    for d in (1, 2)
] + [{"machine": "unknown", "log": "notes.log", "status": "notes.log:1: not a candump -L line"}]
CYCLES = [
    (m, f"{m}-1.log", T0 + 50.0 * k, None if k == 0 else 45.0 + k % 7, 20.0 + k % 5)
    for m in ("L120-01", "L120-02")
    for k in range(60)
]
FAULTS = [(T0 + 60.0 * k, "input_timeout", 3 * k) for k in range(10)] + [(T0, "starting", 28)]


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_the_page_embeds_five_figures_and_the_tables(tmp_path):
    import matplotlib.image as mpimg

    path = tmp_path / "report.html"
    write_report(path, ROWS, CYCLES, FAULTS, period_s=0.02)
    page = path.read_text()
    images = _images(page)
    assert len(images) == 5
    for png in images:
        pixels = mpimg.imread(io.BytesIO(png), format="png")
        assert pixels.shape[0] > 100 and pixels.std() > 0.01  # drawn, not blank
    assert re.search(r"<script|<link|src=\"http", page) is None  # nothing to fetch or run
    # the machines' table (a header and 2 machines) and the summary (a header and 5 logs)
    assert page.count("<tr") == 3 + 1 + len(ROWS) and page.count('class="failed"') == 1
    assert "5 logs, 4 ok, 1 failed; 2 machines" in page


@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs chromium (Debian package)")
def test_the_page_renders_in_headless_chromium_without_console_messages(tmp_path):
    import matplotlib.image as mpimg

    path = tmp_path / "report.html"
    write_report(path, ROWS, CYCLES, FAULTS, period_s=0.02)
    shot = tmp_path / "report.png"
    run = subprocess.run(
        [
            "chromium",
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--window-size=1200,2600",
            "--enable-logging=stderr",
            "--v=0",
            f"--screenshot={shot}",
            path.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    console = [line for line in run.stderr.splitlines() if ":CONSOLE" in line]
    assert console == []
    pixels = mpimg.imread(shot)
    assert pixels.shape[:2] == (2600, 1200)
    # the figures' colours are on the screenshot: the phase bars' travel blue, for one
    travel = (pixels[..., 0] < 0.6) & (pixels[..., 2] > 0.75) & (pixels[..., 1] < 0.7)
    assert travel.sum() > 2000


def test_one_row_per_machine_by_hand() -> None:
    from can_gateway.fleet.report import per_machine_rows

    ok = [r for r in ROWS if r["status"] == "ok"]
    rows = {m["machine"]: m for m in per_machine_rows(ok, CYCLES)}
    assert sorted(rows) == ["L120-01", "L120-02"]
    m = rows["L120-01"]
    assert m["logs"] == 2 and m["hours"] == 2.0
    assert m["y_cycles"] == 140 and m["cycles_per_hour"] == 70.0
    times = [45.0 + k % 7 for k in range(1, 60)]  # the first cycle of each is untimed
    assert m["mean_cycle_s"] == round(sum(times) / len(times), 2)
    assert m["energy_per_cycle_kj"] == round(sum(20.0 + k % 5 for k in range(1, 60)) / 59, 2)
    assert m["regen_share"] == 0.1  # 2 x 360 s of 7200 s
    assert m["fault_minutes"] == round((30 + 60 + 0.5 + 0.5) / 60, 2)


def test_fault_bins_far_apart_are_not_one_squeezed_timeline(tmp_path) -> None:
    """A logger whose clock starts at 1970 beside one of this year: the timeline says so
    instead of drawing 56 years; the per-machine minutes carry the faults."""
    far = FAULTS + [(60.0, "input_timeout", 50)]
    path = tmp_path / "report.html"
    write_report(path, ROWS, CYCLES, far, period_s=0.02)
    page = path.read_text()
    assert len(_images(page)) == 5
    assert "not drawn: the logs span 19676 days" in page
    write_report(path, ROWS, CYCLES, FAULTS, period_s=0.02)  # 10 minutes of bins: drawn
    assert "not drawn" not in path.read_text()
