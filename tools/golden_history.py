"""Check the golden logs at every commit of a range, each commit against its own references.

    python tools/golden_history.py BASE..HEAD [--first-parent]

For a behaviour-preserving series of moves: each commit's code is exported (git archive)
into a scratch folder, its own `tests/golden/golden.py --update-refs` writes the outputs
there, and they are compared byte for byte with the references that commit holds. Prints
one line a commit and exits 1 when any commit's outputs differ from its references (or it
cannot run). A commit that changed the references on purpose passes when its code writes
what it says; a commit of a branch begun before the golden logs is listed as n/a.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def git(*args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True
    ).stdout


def check(commit: str, scratch: Path) -> tuple[bool | None, str]:
    """(passed, what golden.py found) for `commit`; None when it has no golden logs yet.

    The commit's own golden.py regenerates its references in the scratch tree
    (`--update-refs`), and every file under tests/golden/ is compared with the commit's.
    The references of the first commits held the checkout's absolute path (/work/main,
    made relative in a later commit): the scratch folder's path is read as that one.
    """
    tree = scratch / commit[:12]
    tree.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True
    ).stdout
    tar = tree / "tree.tar"
    tar.write_bytes(archive)
    with tarfile.open(tar) as t:
        t.extractall(tree, filter="data")
    tar.unlink()
    golden = tree / "tests" / "golden"
    if not (golden / "golden.py").exists():
        return None, "no golden logs at this commit (a branch that began before them)"
    before = {p: p.read_bytes() for p in golden.rglob("*") if p.is_file()}
    env = dict(os.environ, PYTHONPATH=str(tree))

    def python(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, *args], cwd=tree, env=env, capture_output=True, text=True
        )

    where = python("-c", "import can_gateway; print(can_gateway.__file__)").stdout.strip()
    if not where.startswith(str(tree)):  # an installed copy would shadow the commit's code
        return False, f"imports can_gateway from {where or '?'}, not from the commit"
    run = python("tests/golden/golden.py", "--update-refs")
    if run.returncode != 0:
        lines = (run.stdout + run.stderr).strip().splitlines() or ["(no output)"]
        return False, f"golden.py failed: {lines[-1]}"
    here = str(tree).encode()
    changed = sorted(
        str(p.relative_to(golden))
        for p in golden.rglob("*")
        if p.is_file()
        and "__pycache__" not in p.parts
        and p.read_bytes().replace(here, b"/work/main") != before.get(p)
    )
    if changed:
        return False, f"{len(changed)} files differ: {', '.join(changed[:4])}"
    return True, f"{len(before)} files under tests/golden/ identical"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("range", help="BASE..HEAD: every commit after BASE up to HEAD")
    parser.add_argument(
        "--first-parent", action="store_true", help="only the commits of main's own line"
    )
    args = parser.parse_args()
    extra = ["--first-parent"] if args.first_parent else []
    commits = git("rev-list", "--reverse", *extra, args.range).split()
    failed = checked = 0
    verdicts = {True: "ok  ", False: "FAIL", None: "n/a "}
    with tempfile.TemporaryDirectory(prefix="golden-history-") as tmp:
        for n, commit in enumerate(commits, 1):
            start = time.perf_counter()
            ok, last = check(commit, Path(tmp))
            shutil.rmtree(Path(tmp) / commit[:12], ignore_errors=True)
            subject = git("log", "-1", "--format=%s", commit).strip()[:70]
            print(
                f"{n:3}/{len(commits)} {commit[:8]} {verdicts[ok]} "
                f"{time.perf_counter() - start:5.1f} s  {last}  | {subject}",
                flush=True,
            )
            failed += ok is False
            checked += ok is not None
    print(f"{checked - failed} of {checked} commits with golden logs hold their references")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
