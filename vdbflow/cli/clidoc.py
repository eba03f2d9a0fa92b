"""The CLI reference (docs/cli.md), generated from the parser itself.

``python -m vdbflow.cli.clidoc > docs/cli.md`` regenerates it; a test checks the
committed page equals what the parser says, so the reference cannot rot.
"""

from __future__ import annotations

import argparse
import os

from . import build_parser


def _help(parser: argparse.ArgumentParser) -> str:
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps by terminal width; fix it for reproducibility
    try:
        return parser.format_help()
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def reference() -> str:
    parser = build_parser()
    parser.prog = "vdbflow"
    out = [
        "# vdbflow command reference",
        "",
        "Generated from the parser (`python -m vdbflow.cli.clidoc > docs/cli.md`).",
        "",
        "```",
        _help(parser).rstrip(),
        "```",
        "",
    ]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        out += [f"## vdbflow {name}", "", "```", _help(p).rstrip(), "```", ""]
    return "\n".join(out)


if __name__ == "__main__":  # pragma: no cover
    print(reference(), end="")
