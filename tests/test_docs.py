"""The Python examples of the docs run, in order, and the CLI reference matches the parser."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


@pytest.mark.parametrize("doc", ["docs/python-api.md", "README.md"])
def test_examples_run(doc, tmp_path, monkeypatch):
    blocks = _blocks(ROOT / doc)
    assert blocks, f"{doc} has no python examples"
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "__docs__"}
    for i, code in enumerate(blocks):
        exec(compile(code, f"{doc}[{i}]", "exec"), ns)


def test_cli_reference_is_current():
    from vdbflow.cli.clidoc import reference

    doc = (ROOT / "docs" / "cli.md").read_text()
    assert doc == reference(), "docs/cli.md is stale: run `python -m vdbflow.cli.clidoc > docs/cli.md`"
