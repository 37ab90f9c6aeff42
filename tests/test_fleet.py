"""`can-gateway fleet` on a real Dask cluster (scheduler + 2 workers) and on its LocalCluster.

The logs are short simulator runs (one or two Y cycles each): one gzipped, one
cut in the middle of a line (power loss), one that is no log at all.
"""

from __future__ import annotations

import gzip
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

import pyarrow.dataset as ds  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from can_gateway.cli import main  # noqa: E402
from can_gateway.sim import simulate, write_bus_log, write_truth_csv  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DECISION_KEYS = ("t", "phase", "raw_phase", "confidence", "regen", "fault", "recovered_kj")


@pytest.fixture(scope="module")
def fleet_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """root/m1..m6: five simulated machines' logs and a text file named like a log."""
    root = tmp_path_factory.mktemp("fleet_logs")
    labels = root / "labels"
    labels.mkdir()
    for i in range(1, 6):
        folder = root / f"m{i}"
        folder.mkdir()
        result = simulate(cycles=2 if i == 4 else 1, seed=40 + i)
        write_bus_log(result, folder / f"day{i}.log", seed=i)
        write_truth_csv(result, labels / f"day{i}.csv")
    plain = root / "m2" / "day2.log"
    with plain.open("rb") as f, gzip.open(root / "m2" / "day2.log.gz", "wb") as g:
        shutil.copyfileobj(f, g)
    plain.unlink()
    cut = root / "m3" / "day3.log"
    data = cut.read_bytes()
    middle = data.index(b"\n", len(data) // 2) + 12  # 11 characters into a line
    cut.write_bytes(data[:middle])
    (root / "labels" / "day3.csv").unlink()  # its labels would run past the cut
    (root / "m6").mkdir()
    (root / "m6" / "notes.log").write_text("service visit: boom sensor replaced\n")
    return root


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def dask_cluster():
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1; yields the address."""
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    dask = [sys.executable, "-m", "dask"]
    common = ["--no-dashboard"]
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), *common],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [*dask, "worker", address, "--nthreads", "1", "--host", "127.0.0.1"]
                    + ["--no-nanny", *common],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()


def _replay_decisions(log: Path, tmp_path: Path) -> list[dict]:
    out = tmp_path / (log.name + ".jsonl")
    assert main(["replay", str(log), "--out", str(out), "--quiet"]) == 0
    return [json.loads(line) for line in out.read_text().splitlines()]


def test_fleet_on_a_running_cluster(fleet_logs, dask_cluster, tmp_path, capsys):
    from distributed import Client

    out = tmp_path / "out"
    args = [str(fleet_logs / "m*"), "--out", str(out), "--scheduler", dask_cluster]
    args += ["--machine-from", "dir", "--labels-dir", str(fleet_logs / "labels")]
    assert main(["fleet", *args]) == 1
    captured = capsys.readouterr()
    assert "6 logs, 5 ok, 1 failed" in captured.out
    assert "fleet: 6/6" in captured.err  # piped: plain progress lines

    summary = pq.read_table(out / "summary.parquet").to_pylist()
    assert [r["log"] for r in summary] == [
        "day1.log",
        "day2.log.gz",
        "day3.log",
        "day4.log",
        "day5.log",
        "notes.log",
    ]
    failed = [r for r in summary if r["status"] != "ok"]
    assert len(failed) == 1 and failed[0]["log"] == "notes.log"
    assert "notes.log:1: not a candump -L line" in failed[0]["status"]
    rows = {r["log"]: r for r in summary}
    assert "last line cut" in rows["day3.log"]["warning"]
    assert [rows[f"day{i}.log"]["machine"] for i in (1, 3, 4, 5)] == ["m1", "m3", "m4", "m5"]
    # one Y cycle a simulated cycle (day4 has two), whatever blips the decisions hold; a
    # simulated log starts loaded (an unloading first, no cycle), and day3 is cut 38 s in,
    # before its loading
    names = ["day1.log", "day2.log.gz", "day3.log", "day4.log", "day5.log"]
    assert [rows[n]["y_cycles"] for n in names] == [1, 1, 0, 2, 1]
    assert rows["day4.log"]["mean_cycle_s"] > 10
    assert rows["day1.log"]["accuracy"] > 0.8 and rows["day3.log"]["accuracy"] is None
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert len(csv_lines) == 7 and csv_lines[0].startswith("machine,log,status,start,end")

    decisions = ds.dataset(out / "decisions", format="parquet", partitioning="hive").to_table()
    assert set(decisions.column("machine").to_pylist()) == {"m1", "m2", "m3", "m4", "m5"}
    # one log of each kind (plain, gzipped, cut) against `replay` (each replay costs seconds)
    for name, path in [
        ("day1.log", fleet_logs / "m1" / "day1.log"),
        ("day2.log.gz", fleet_logs / "m2" / "day2.log.gz"),
        ("day3.log", fleet_logs / "m3" / "day3.log"),
    ]:
        ours = decisions.filter(ds.field("log") == name).select(list(DECISION_KEYS)).to_pylist()
        assert ours == _replay_decisions(path, tmp_path), name
        assert rows[name]["decisions"] == len(ours)
    assert (
        decisions.num_rows
        == sum(rows[f"day{i}.log"]["decisions"] for i in (1, 3, 4, 5))
        + rows["day2.log.gz"]["decisions"]
    )

    page = (out / "report.html").read_text()
    for figure in ("phase-share", "cycle-time", "energy-per-cycle", "faults"):
        assert f'id="{figure}"' in page
    assert page.count("data:image/png;base64,") == 5 and 'class="failed"' in page

    with Client(dask_cluster, timeout=10) as client:  # the cluster is still serving
        assert len(client.scheduler_info(n_workers=-1)["workers"]) == 2
        assert client.submit(sum, [1, 2, 3]).result(timeout=30) == 6


def test_interrupt_cancels_the_run_and_leaves_the_cluster(fleet_logs, dask_cluster, tmp_path):
    from distributed import Client

    from can_gateway.config import Settings
    from can_gateway.fleet.inputs import log_inputs
    from can_gateway.fleet.run import run_fleet
    from can_gateway.fleet.task import make_job

    logs = log_inputs([str(fleet_logs)]) * 3  # more tasks than workers: some still queued

    def interrupt(row, done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_fleet(
            logs, make_job(Settings(), None), tmp_path, scheduler=dask_cluster, on_done=interrupt
        )
    with Client(dask_cluster, timeout=10) as client:
        deadline = time.monotonic() + 20
        left = -1
        while time.monotonic() < deadline:
            left = client.run_on_scheduler(
                lambda dask_scheduler: sum(
                    k.startswith("fleet-log-") for k in map(str, dask_scheduler.tasks)
                )
            )
            if left == 0:
                break
            time.sleep(0.2)
        assert left == 0
        assert client.submit(sum, [1, 2]).result(timeout=30) == 3


def test_fleet_default_local_cluster_names_machines_by_source_address(fleet_logs, tmp_path):
    out = tmp_path / "out"
    logs = [str(fleet_logs / "m2")]  # a directory: its gzipped log
    assert main(["fleet", *logs, "--out", str(out), "--workers", "1"]) == 0
    summary = pq.read_table(out / "summary.parquet").to_pylist()
    assert [r["status"] for r in summary] == ["ok"]
    # the simulator's ECUs: hydraulics 0x21, drive 0x03
    assert {r["machine"] for r in summary} == {"sa-03-21"}
    assert (out / "decisions" / "machine=sa-03-21" / "day2.log.gz.parquet").is_file()
    assert (out / "report.html").stat().st_size > 10_000


def test_fleet_without_the_extra_says_so_in_one_line(monkeypatch, capsys, tmp_path):
    for name in list(sys.modules):
        if name.startswith(("can_gateway.fleet", "can_gateway.cli.fleet")):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["fleet", str(tmp_path), "--out", str(tmp_path / "out")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'distributed'" in err[0] and "can-gateway[fleet]" in err[0]
