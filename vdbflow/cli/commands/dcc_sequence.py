"""``vdbflow dcc-sequence``: whole-frame files and a USD layer a DCC plays, for an existing cache."""

from __future__ import annotations

HELP = "write CACHE/dcc/vel.FFFF.vdb (one file a frame, hard links) and motion_dcc.usda for DCCs"


def add_arguments(p) -> None:
    p.add_argument("cache", metavar="CACHE", help="a motion cache folder (motion.json)")
    p.add_argument(
        "--copy",
        action="store_true",
        help="copy the frames' files instead of hard-linking them (default: hard links, copies where "
        "the file system refuses them)",
    )
    p.add_argument("--no-usd", action="store_true", help="the files only, not motion_dcc.usda")


def run(args) -> int:
    from ...app.dcc import DCC_DIR, DCC_USD, write_dcc_sequence

    man, counts = write_dcc_sequence(args.cache, copy=args.copy, write_usd=not args.no_usd)
    how = ", ".join(f"{n} {'hard links' if k == 'link' else 'copies'}" for k, n in counts.items() if n)
    usd = "" if args.no_usd else f" and {man.cache_dir / DCC_USD}"
    print(f"{len(man.samples)} whole-frame files ({how}) in {man.cache_dir / DCC_DIR}{usd}")
    return 0
