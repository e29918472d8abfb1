"""The field report: one self-contained HTML file (figures embedded), built with Jinja2.

The report opens offline (from a USB stick): every figure is a PNG embedded as a
``data:`` URI, the style sheet is inline, and nothing is fetched from the network.
"""

from __future__ import annotations

import base64
import datetime as _dt
import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dirtcone import __version__
from dirtcone.io import atomic_write


@dataclass
class Figure:
    title: str
    caption: str
    png: bytes

    @property
    def png_base64(self) -> str:
        return base64.b64encode(self.png).decode("ascii")

    @classmethod
    def from_matplotlib(cls, fig, title: str, caption: str, dpi: int = 110) -> Figure:
        from dirtcone.plotting import close

        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        close(fig)
        return cls(title, caption, buf.getvalue())

    @classmethod
    def from_file(cls, path: str | os.PathLike, title: str, caption: str) -> Figure:
        return cls(title, caption, Path(path).read_bytes())


@dataclass(frozen=True)
class Link:
    """A table cell that links to a file beside the report (a relative ``href``)."""

    href: str
    text: str

    def __str__(self) -> str:
        return self.text


@dataclass
class Table:
    header: Sequence[str]
    rows: Sequence[Sequence[object]]
    caption: str = ""


@dataclass
class Section:
    title: str
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: a line of small print under the title (what the section shows, in one sentence)
    lead: str = ""

    @property
    def anchor(self) -> str:
        return "".join(c if c.isalnum() else "-" for c in self.title.lower()).strip("-")


def _fmt(value) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        return f"{value:.4g}"
    return str(value)


def render_report(sections: Sequence[Section], *, title: str, subtitle: str = "",
                  warnings: Sequence[str] = (), errors: Sequence[str] = ()) -> str:
    """The report's HTML text. Each warning is shown once, in the list at the end (the
    nav bar links to it); a section with warnings says how many, with a link."""
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("dirtcone.pipeline", "templates"),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined)
    env.filters["fmt"] = _fmt
    template = env.get_template("report.html.j2")
    unique = list(dict.fromkeys([*warnings, *(w for s in sections for w in s.warnings)]))
    return template.render(
        title=title, subtitle=subtitle, sections=list(sections), warnings=unique,
        errors=list(errors), version=__version__,
        created=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"))


def write_report(path: str | os.PathLike, sections: Sequence[Section], **kwargs) -> Path:
    """Render and write the report atomically; returns its path."""
    html = render_report(sections, **kwargs)
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(html)
    return Path(path)
