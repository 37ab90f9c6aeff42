"""The end the evidence tools share (coverage_check.py; mutation.py and fuzz_parsers.py
write the same report): the --json file and the exit status."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def finish_report(path: Path | None, key: str, results: dict[str, Any], failed: bool) -> int:
    """Write {key: results} to `path` when one is given (its folder made), as indented JSON;
    return the exit status, 1 if `failed`."""
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({key: results}, indent=2) + "\n")
    return 1 if failed else 0
