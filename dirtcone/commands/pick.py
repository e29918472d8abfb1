"""``dirtcone pick SITE.toml|FRAME.jpg``: a page to click the site file's pixel coordinates."""

from __future__ import annotations

from dirtcone.commands._say import say


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "pick", help="write a page to click the mask, scale and cone points on a frame",
        description="Write one self-contained HTML page (no server needed: open it in a "
                    "browser) that shows the site's reference frame, or the frame given. "
                    "Click the static-mask polygons, the scale points and each cone's top "
                    "and base points (wheel: zoom; right button or Shift + drag: pan), then "
                    "copy or download the [camera] static_mask, [camera.scale] and [[cones]] "
                    "tables for the site file. A site file's own points are drawn and can be "
                    "edited.")
    p.add_argument("source", metavar="SITE.toml|FRAME.jpg",
                   help="a site file with [camera] (its reference frame is shown) or a frame")
    p.add_argument("--merge", metavar="PICKS.toml", default=None,
                   help="instead of the page: merge the page's downloaded tables into the "
                        "site file SITE.toml, replacing its keys (nothing declared twice), "
                        "and write the result to --out (default SITE_picked.toml)")
    p.add_argument("--out", default=None, metavar="PAGE.html|SITE.toml",
                   help="the page to write (default pick.html), or with --merge the merged "
                        "site file")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    if args.merge is not None:
        from dirtcone.errors import ConfigError
        from dirtcone.pipeline.pick import write_merged_site

        site = Path(args.source)
        if site.suffix.lower() != ".toml":
            raise ConfigError(f"--merge: give the site file (.toml) to merge into, not "
                              f"{site}")
        out = Path(args.out) if args.out else site.with_name(f"{site.stem}_picked.toml")
        path = write_merged_site(site, args.merge, out)
        say(args, f"wrote {path}: {site} with the tables of {args.merge}; check it with "
                  f"dirtcone run {path} --check")
        return 0
    from dirtcone.pipeline.pick import write_pick_page

    path = write_pick_page(args.source, args.out or "pick.html")
    say(args, f"wrote {path}: open it in a browser, click the points, then download the new "
              f"site file or merge the tables into yours (dirtcone pick SITE.toml --merge "
              f"picks.toml), and check it with dirtcone run SITE.toml --check")
    return 0
