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
    p.add_argument("--out", default="pick.html", metavar="PAGE.html",
                   help="the page to write (default pick.html)")
    p.set_defaults(func=run)


def run(args) -> int:
    from dirtcone.pipeline.pick import write_pick_page

    path = write_pick_page(args.source, args.out)
    say(args, f"wrote {path}: open it in a browser, click the points, copy the tables into "
              f"the site file, then check them with dirtcone run SITE.toml --check")
    return 0
