"""The project's Markdown documents as data for the tests that hold them to the code: fenced
shell examples (to run them), tables, sections and the names in backticks (to compare the
documented fields, flags and keys with the real ones). Parsed with markdown-it-py."""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest
from markdown_it import MarkdownIt
from markdown_it.token import Token

ROOT = Path(__file__).resolve().parents[1]
# the executable-docs test's summary lines, printed by tests/integration/conftest.py
DOC_EXAMPLES_SUMMARY = pytest.StashKey[list[str]]()
SHELL_LANGUAGES = ("sh", "bash", "shell", "console")
ILLUSTRATIVE = re.compile(r"^#\s*illustrative\b\W*(.*)$", re.IGNORECASE)


@dataclass(frozen=True)
class ShellExample:
    """One fenced shell block: where it is, its commands as a script, and why it is not run
    when it is illustrative (its first line says ``# illustrative: why``, or its info string
    does: ```` ```sh illustrative: why ````)."""

    doc: str
    line: int  # 1-based line of the opening fence
    script: str
    commands: tuple[str, ...]
    illustrative: str | None

    @property
    def where(self) -> str:
        return f"{self.doc}:{self.line}"


@dataclass(frozen=True)
class Table:
    heading: str  # the nearest heading above it
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]  # the cells' Markdown source


@cache
def _tokens(doc: str) -> tuple[Token, ...]:
    text = (ROOT / doc).read_text(encoding="utf-8")
    return tuple(MarkdownIt("commonmark").enable("table").parse(text))


def _commands(lang: str, content: str) -> tuple[str, tuple[str, ...]]:
    """The block as a script, and its commands (continuation lines joined, comments out)."""
    lines = content.splitlines()
    if lang == "console":  # "$ command" lines; the rest is output
        lines = [ln[2:] for ln in lines if ln.startswith("$ ")]
    script = "\n".join(lines) + "\n"
    joined = re.sub(r"\\\n\s*", " ", script)
    commands = tuple(
        ln.strip() for ln in joined.splitlines() if ln.strip() and not ln.strip().startswith("#")
    )
    return script, commands


def shell_examples(doc: str) -> list[ShellExample]:
    out = []
    for tok in _tokens(doc):
        lang = tok.info.split()[0] if tok.info else ""
        if tok.type != "fence" or lang not in SHELL_LANGUAGES:
            continue
        first = tok.content.lstrip().splitlines()[0] if tok.content.strip() else ""
        # the marker: the block's first line, or its info string after the language
        # (```sh illustrative: why), which keeps the block itself to its commands
        marker = ILLUSTRATIVE.match(first.strip()) or ILLUSTRATIVE.match(
            "# " + " ".join(tok.info.split()[1:])
        )
        script, commands = _commands(lang, tok.content)
        assert tok.map is not None
        out.append(
            ShellExample(
                doc,
                tok.map[0] + 1,
                script,
                commands,
                None if marker is None else marker.group(1).strip(),
            )
        )
    return out


def fences(doc: str, lang: str) -> list[tuple[str, str]]:
    """(the nearest heading above, content) of every fenced block in ``lang``."""
    out, heading = [], ""
    tokens = _tokens(doc)
    for i, tok in enumerate(tokens):
        if tok.type == "heading_open":
            heading = tokens[i + 1].content
        elif tok.type == "fence" and tok.info.split()[:1] == [lang]:
            out.append((heading, tok.content))
    return out


def tables(doc: str) -> list[Table]:
    out: list[Table] = []
    heading = ""
    tokens = _tokens(doc)
    header: list[str] = []
    rows: list[list[str]] = []
    row: list[str] = []
    in_head = False
    for i, tok in enumerate(tokens):
        if tok.type == "heading_open":
            heading = tokens[i + 1].content
        elif tok.type == "thead_open":
            in_head, header, rows = True, [], []
        elif tok.type == "thead_close":
            in_head = False
        elif tok.type == "tr_open":
            row = []
        elif tok.type == "tr_close" and not in_head:
            rows.append(row)
        elif tok.type == "inline" and tokens[i - 1].type in ("th_open", "td_open"):
            (header if in_head else row).append(tok.content)
        elif tok.type == "table_close":
            out.append(Table(heading, tuple(header), tuple(tuple(r) for r in rows)))
    return out


def table_after(doc: str, heading_prefix: str) -> Table:
    """The first table under the heading that starts with ``heading_prefix``."""
    for t in tables(doc):
        if t.heading.startswith(heading_prefix):
            return t
    raise AssertionError(f"no table under a heading {heading_prefix!r} in {doc}")


def section(doc: str, heading_prefix: str) -> str:
    """The Markdown source from the heading that starts with ``heading_prefix`` to the next
    heading of the same or a higher level."""
    lines = (ROOT / doc).read_text(encoding="utf-8").splitlines()
    start = level = None
    for i, ln in enumerate(lines):
        m = re.match(r"^(#+)\s+(.*)$", ln)
        if m is None:
            continue
        if start is None and m.group(2).startswith(heading_prefix):
            start, level = i, len(m.group(1))
        elif start is not None and level is not None and len(m.group(1)) <= level:
            return "\n".join(lines[start:i])
    if start is None:
        raise AssertionError(f"no heading {heading_prefix!r} in {doc}")
    return "\n".join(lines[start:])


def code_spans(markdown: str) -> list[str]:
    """The text of every `code span` in a piece of Markdown source (not fenced blocks)."""
    return [
        child.content
        for tok in MarkdownIt("commonmark").enable("table").parse(markdown)
        if tok.type == "inline"
        for child in tok.children or ()
        if child.type == "code_inline"
    ]


def json_keys(text: str) -> set[str]:
    """Every "key": of a JSON(-like) example ("..." placeholders left out)."""
    return {k for k in re.findall(r'"([^"]+)"\s*:', text) if k != "..."}


def flags(text: str) -> set[str]:
    """Every --long-option named in ``text``."""
    return set(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", text))
