"""Branch coverage of the safety core: 100 %, or every uncovered line and branch listed.

    .venv/bin/python tools/coverage_check.py [--module NAME] [--json OUT]

Each safety module (the list of tools/mutation.py) is measured with coverage.py
(`--branch`) under the tests that cover that module only, single process, so a line
counts as covered only when the module's own tests run it. An uncovered line or
branch is allowed only when tests/coverage_exceptions.toml lists it: module, the
line's text (stripped; a branch is listed by the text of the line it starts from)
and a one-line reason; the list names open test gaps as such ("gap: ..."), so
they stay visible. Exit status 1 when a module has a missing line or branch that
is not listed; listed entries that are covered now are reported as stale.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from json_report import finish_report  # noqa: E402
from mutation import MODULES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
EXCEPTIONS = ROOT / "tests" / "coverage_exceptions.toml"


def load_exceptions(path: Path = EXCEPTIONS) -> dict[str, dict[str, str]]:
    """{module: {stripped line text: reason}}."""
    if not path.exists():
        return {}
    out: dict[str, dict[str, str]] = {}
    for e in tomllib.loads(path.read_text("utf-8")).get("uncovered", []):
        if e["module"] not in MODULES or not e["reason"].strip():
            raise SystemExit(f"{path}: bad entry {e}")
        out.setdefault(e["module"], {})[e["line"].strip()] = e["reason"]
    return out


def measure(name: str) -> dict[str, Any]:
    mod = MODULES[name]
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"coverage-{name}-") as tmp:
        data = Path(tmp) / ".coverage"
        env = dict(os.environ, PYTHONPATH=str(ROOT), HYPOTHESIS_STORAGE_DIRECTORY=tmp)
        run = subprocess.run(
            [
                sys.executable,
                "-m",
                "coverage",
                "run",
                "--branch",
                f"--data-file={data}",
                f"--include={mod.path}",
                "-m",
                "pytest",
                "-q",
                "-p",
                "no:cacheprovider",
                "--hypothesis-seed=0",
                *mod.tests,
            ],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
        )
        if run.returncode != 0:
            raise SystemExit(f"{name}: tests failed under coverage:\n{run.stdout[-3000:]}")
        out = Path(tmp) / "cov.json"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "coverage",
                "json",
                f"--data-file={data}",
                f"--include={mod.path}",
                "-o",
                str(out),
                "-q",
            ],
            cwd=ROOT,
            env=env,
            check=True,
        )
        report = json.loads(out.read_text())
    files = report["files"]
    entry = files.get(mod.path) or next(iter(files.values()))
    s = entry["summary"]
    return {
        "lines": s["num_statements"],
        "missing_lines": entry["missing_lines"],
        "branches": s["num_branches"],
        "missing_branches": entry["missing_branches"],
        "excluded_lines": s["excluded_lines"],
        "line_percent": round(100.0 * s["covered_lines"] / max(s["num_statements"], 1), 2),
        "branch_percent": round(100.0 * s["covered_branches"] / max(s["num_branches"], 1), 2),
        "seconds": round(time.monotonic() - started, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--module", action="append", choices=sorted(MODULES))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    results = {}
    failed = False
    exceptions = load_exceptions()
    for name in args.module or list(MODULES):
        r = measure(name)
        path = MODULES[name].path
        lines = (ROOT / path).read_text("utf-8").splitlines()
        listed = exceptions.get(name, {})
        used: set[str] = set()
        unlisted = []
        for kind, where, line in [("line", str(n), n) for n in r["missing_lines"]] + [
            ("branch", f"{a}->{b}", a) for a, b in r["missing_branches"]
        ]:
            text = lines[line - 1].strip()
            if text in listed:
                used.add(text)
            else:
                unlisted.append(f"{kind} {path}:{where}  {text}")
        r["listed"] = len(used)
        r["unlisted"] = unlisted
        r["stale_exceptions"] = sorted(set(listed) - used)
        results[name] = r
        print(
            f"{name}: lines {r['line_percent']} % of {r['lines']}, branches "
            f"{r['branch_percent']} % of {r['branches']}; uncovered {len(r['missing_lines'])} "
            f"lines, {len(r['missing_branches'])} branches ({len(used)} listed lines; "
            f"{r['seconds']} s)"
        )
        for u in unlisted:
            print(f"  not covered and not listed: {u}")
        for t in r["stale_exceptions"]:
            print(f"  listed but covered now (remove it): {t}")
        failed |= bool(unlisted)
    return finish_report(args.json, "modules", results, failed)


if __name__ == "__main__":
    raise SystemExit(main())
