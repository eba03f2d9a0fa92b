"""One helper for tests that run code in a new Python process and read what it printed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child_json(code: str, *args: str, env: dict, timeout: float = 600.0) -> dict:
    """Run ``python -c code *args`` with ``env`` (and this checkout on ``PYTHONPATH``); the JSON of its
    last line of output (its exit status 0, else its stderr is the failure)."""
    r = subprocess.run(
        [sys.executable, "-c", code, *args],
        env={**env, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])
