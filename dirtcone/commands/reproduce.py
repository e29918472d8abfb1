"""``dirtcone reproduce``: recompute the paper's stated results into docs/reproduction.md."""

from __future__ import annotations

from pathlib import Path

from dirtcone.commands._say import say


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reproduce", help="recompute the paper's stated results (docs/reproduction.md)",
        description="Recompute every stated result of the paper from its stated parameters "
                    "and write a Markdown table with the differences and their reasons.")
    p.add_argument("--values", default=str(Path("..") / "shared" / "reference" /
                                           "paper_values.toml"),
                   help="the paper's values (default: ../shared/reference/paper_values.toml)")
    p.add_argument("--out", default="docs/reproduction.md", help="Markdown file to write")
    p.set_defaults(func=run)


def run(args) -> int:
    from dirtcone.pipeline.reproduce import write_reproduction

    rows = write_reproduction(args.values, args.out)
    differs = sum(r.verdict != "agrees" and r.paper is not None for r in rows)
    say(args, f"wrote {args.out}: {len(rows)} quantities, {differs} differ from the paper "
              f"(reasons in the file)")
    return 0
