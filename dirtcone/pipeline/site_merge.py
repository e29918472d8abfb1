"""Merge the pick page's tables into a site file, as text: each key the picks give replaces
the site file's (or is added), nothing is declared twice, and every other line (comments,
other keys, ``[cones.model]``) is kept as written.

The unit of a TOML file here is a *section* (a table header and its lines) made of
*entries* (one key and its value's lines, which may span several lines: a multi-line
``static_mask`` array). A value ends at the first line where the key's lines parse as TOML;
so a line inside a multi-line array that starts with ``[`` is never read as a header.
``[[cones]]`` elements are matched by ``name``; a cone of the picks that the site file does
not have is appended, with its sub-tables; the site file's cones that the picks do not
name are kept.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field

from dirtcone.errors import ConfigError

_HEADER = re.compile(r"^\s*\[")


@dataclass
class _Entry:
    key: str | None                        # None: blank or comment lines
    lines: list[str]


@dataclass
class _Section:
    path: tuple[str, ...]                  # () for the lines before the first header
    array: bool                            # a [[...]] header
    header: list[str] = field(default_factory=list)
    entries: list[_Entry] = field(default_factory=list)

    def text(self) -> str:
        return "".join(self.header + [ln for e in self.entries for ln in e.lines])

    def value(self, key: str):
        for e in self.entries:
            if e.key == key:
                return tomllib.loads("".join(e.lines))[key]
        return None


def _header_path(line: str, where: str) -> tuple[tuple[str, ...], bool]:
    try:
        doc = tomllib.loads(line)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: {line.strip()!r} is not a TOML table header ({exc})"
                          ) from None
    path, node = [], doc
    while isinstance(node, (dict, list)) and node:
        if isinstance(node, list):
            node = node[0]
            continue
        (key, node), = node.items()
        path.append(key)
    return tuple(path), line.lstrip().startswith("[[")


def _sections(text: str, where: str) -> list[_Section]:
    """The sections of a TOML text (``where`` names it in errors)."""
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where} is not valid TOML: {exc}") from None
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    sections = [_Section((), False)]
    i = 0
    while i < len(lines):
        line = lines[i]
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            sections[-1].entries.append(_Entry(None, [line]))
            i += 1
            continue
        if _HEADER.match(line):
            path, array = _header_path(line, where)
            sections.append(_Section(path, array, [line]))
            i += 1
            continue
        j = i + 1                  # the key's value: the first span of lines that parses
        while True:
            try:
                doc = tomllib.loads("".join(lines[i:j]))
                break
            except tomllib.TOMLDecodeError:
                if j >= len(lines):
                    raise ConfigError(f"{where}: the value at line {i + 1} does not end"
                                      ) from None
                j += 1
        sections[-1].entries.append(_Entry(next(iter(doc)), lines[i:j]))
        i = j
    return sections


def _blocks(sections: list[_Section]) -> list[list[_Section]]:
    """Sections grouped: each ``[[array]]`` element with the sub-tables that follow it,
    every other section alone."""
    blocks: list[list[_Section]] = []
    for s in sections:
        parent = blocks[-1][0] if blocks and blocks[-1][0].array else None
        if (parent is not None and not s.array and len(s.path) > len(parent.path)
                and s.path[:len(parent.path)] == parent.path):
            blocks[-1].append(s)
        else:
            blocks.append([s])
    return blocks


def _merge_entries(into: _Section, given: _Section) -> None:
    """``given``'s keyed entries replace ``into``'s of the same key or are appended (with
    the comment lines just above them)."""
    pending: list[str] = []
    for e in given.entries:
        if e.key is None:
            pending += [ln for ln in e.lines if ln.strip()]
            continue
        lines, pending = pending + e.lines, []
        at = next((k for k, old in enumerate(into.entries) if old.key == e.key), None)
        if at is not None:
            into.entries[at] = _Entry(e.key, lines)
            continue
        end = len(into.entries)            # before the section's trailing blank lines
        while end > 0 and into.entries[end - 1].key is None and \
                not "".join(into.entries[end - 1].lines).strip():
            end -= 1
        into.entries.insert(end, _Entry(e.key, lines))


def _ensure_blank_end(block: list[_Section]) -> None:
    last = block[-1]
    if not last.text().endswith("\n\n"):
        last.entries.append(_Entry(None, ["\n"]))


def merge_site_text(site_text: str, picks_text: str, *, site_name: str = "the site file",
                    picks_name: str = "the picks") -> str:
    """The site file's text with the picks' keys in it (see the module docstring)."""
    blocks = _blocks(_sections(site_text, site_name))
    prev = len(blocks) - 1                 # where the last table of the picks went
    for given in _blocks(_sections(picks_text, picks_name)):
        head = given[0]
        if head.path == ():
            continue                        # the picks' own header comments
        if head.array:
            name = head.value("name")
            target = next((b for b in blocks if b[0].array and b[0].path == head.path
                           and name is not None and b[0].value("name") == name), None)
        else:
            target = next((b for b in blocks if not b[0].array and b[0].path == head.path),
                          None)
        if target is None:
            # a new table or cone: after the last block of its family ([camera] ...),
            # else after the picks' table before it
            at = max((k for k, b in enumerate(blocks) if b[0].path[:1] == head.path[:1]),
                     default=prev)
            _ensure_blank_end(blocks[at])
            new = [_Section(s.path, s.array, list(s.header), list(s.entries)) for s in given]
            _ensure_blank_end(new)
            blocks.insert(at + 1, new)
            prev = at + 1
            continue
        prev = next(k for k, b in enumerate(blocks) if b is target)
        for s in given:
            into = next((t for t in target if t.path == s.path and t.array == s.array), None)
            if into is None:
                _ensure_blank_end(target)
                target.append(_Section(s.path, s.array, list(s.header), list(s.entries)))
            else:
                _merge_entries(into, s)
    text = "".join(s.text() for b in blocks for s in b).rstrip("\n") + "\n"
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:       # pragma: no cover - a bug here, not input
        raise ConfigError(f"merging {picks_name} into {site_name} gave invalid TOML ({exc})"
                          ) from None
    return text
