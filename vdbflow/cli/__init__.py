"""The ``vdbflow`` command: a parser of subcommands, each in ``vdbflow/cli/commands/``.

A subcommand module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``.  :func:`main` is the commands' edge: a :class:`VdbflowError`
becomes ``error: ...`` on stderr and exit status 1, and so does any ``OSError``
(``error: PATH: what happened``) or ``MemoryError``; other exceptions are bugs
and keep their traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from .. import __version__
from ..core.errors import VdbflowError
from ..core.threads import one_blas_thread

#: subcommand name -> module under vdbflow.cli.commands
COMMANDS = {
    "inspect": "inspect",
    "export": "export",
    "advect": "advect",
    "render": "render",
    "plate": "plate",
    "view": "view",
    "import-mv": "import_mv",
    "import-gltf": "import_gltf",
    "index": "index",
    "dcc-sequence": "dcc_sequence",
    "demo": "demo",
}


def _available(only=None):
    for name, mod in COMMANDS.items():
        if only is not None and name != only:
            continue
        try:
            yield name, importlib.import_module(f"{__package__}.commands.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"{__package__}.commands.{mod}":
                raise


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser; ``only`` (a command's name): with that command alone, so a run
    imports and builds nothing of the others (their options' defaults may import much); ``""``:
    with none."""
    parser = argparse.ArgumentParser(
        prog="vdbflow",
        description="Carry hand-drawn key-frame strokes through sparse OpenVDB velocity fields.",
        epilog="Exit status: 0 done; 1 a vdbflow error (bad input, named on stderr as 'error: ...'); "
        "2 a usage error (bad options); 130 interrupted (Ctrl-C; no file is left half-written). "
        "See docs/farm.md for render-farm jobs.",
    )
    parser.add_argument("--version", action="version", version=f"vdbflow {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module in _available(only):
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        p.add_argument("--version", action="version", version=f"vdbflow {__version__}")  # also after a command
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


#: options whose value may start with "-" (a negative frame spec such as ``-11-144``)
_DASH_VALUE_OPTIONS = ("--frames",)


def join_dash_values(argv: list[str]) -> list[str]:
    """``--frames -11-144`` -> ``--frames=-11-144``, so argparse does not take the value for an option."""
    out = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if (
            a in _DASH_VALUE_OPTIONS
            and i + 1 < len(argv)
            and argv[i + 1].startswith("-")
            and argv[i + 1][1:2].isdigit()
        ):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def os_error_text(exc: OSError) -> str:
    """``PATH: what happened`` for an OSError (both paths for a rename or copy)."""
    what = exc.strerror or str(exc)
    if exc.filename is None:
        return what
    where = os.fsdecode(exc.filename)
    if exc.filename2 is not None:
        where += f" -> {os.fsdecode(exc.filename2)}"
    return f"{where}: {what}"


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit status: 0 done, 1 a vdbflow error (bad input, named on stderr),
    2 a usage error (argparse), 130 interrupted (Ctrl-C; no file is left half-written)."""
    argv = join_dash_values(list(sys.argv[1:] if argv is None else argv))
    # a run of one command builds only its parser, `vdbflow --version` none (`vdbflow --help` and a bad
    # command name: all of them)
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else ("" if argv == ["--version"] else None))
    args = parser.parse_args(argv)  # a usage error exits 2 (SystemExit), as argparse does
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        with warnings.catch_warnings():
            # vdbflow's own warnings (a dropped SVG element, a resampled grid) are one line each
            warnings.filterwarnings("always", category=UserWarning, module=r"vdbflow\.")
            warnings.showwarning = _show_warning
            with one_blas_thread():
                return int(args._run(args) or 0)
    except VdbflowError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {os_error_text(exc)}", file=sys.stderr)
        return 1
    except MemoryError:
        print(
            f"error: out of memory running `vdbflow {args.command}` (ask for less work, or free memory)",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
