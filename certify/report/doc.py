"""A small document model for the report, rendered to Markdown and to HTML from the same blocks.

Every text a block holds is escaped for the format it is rendered to: strings that come from a
checkpoint, a CLI argument or the environment can never become a link, an image, raw HTML or a
table cell boundary. The HTML page embeds only figures this run wrote (named in `figures`,
read from the run's own folder), never a path taken from the text.
"""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from pathlib import Path

from common.shown_text import md_escape, shown


@dataclass(frozen=True)
class Code:
    """Inline code (paths, command lines)."""

    text: str


@dataclass(frozen=True)
class Bold:
    text: str


Inline = str | Code | Bold

_FIGURE_NAME = re.compile(r"^figures/[a-z0-9_]+\.png$")


def _flat(text) -> str:
    """Any value as one line of text (common.shown_text: controls become spaces, bidirectional and
    other format characters are written out)."""
    return shown(text)


def md_code(text) -> str:
    t = _flat(text)
    run = max((len(m) for m in re.findall(r"`+", t)), default=0)
    fence = "`" * (run + 1)
    return f"{fence} {t} {fence}" if run else f"{fence}{t}{fence}"


def _md_inline(parts: tuple[Inline, ...]) -> str:
    out = []
    for p in parts:
        if isinstance(p, Code):
            out.append(md_code(p.text))
        elif isinstance(p, Bold):
            out.append(f"**{md_escape(p.text)}**")
        else:
            out.append(md_escape(p))
    s = "".join(out)
    # a line that starts like a list item or a numbered item would change the block's meaning
    return re.sub(r"^([+\-=]|\d+\.)", r"\\\1", s)


def _html_inline(parts: tuple[Inline, ...]) -> str:
    out = []
    for p in parts:
        if isinstance(p, Code):
            out.append(f"<code>{html.escape(_flat(p.text))}</code>")
        elif isinstance(p, Bold):
            out.append(f"<b>{html.escape(_flat(p.text))}</b>")
        else:
            out.append(html.escape(_flat(p)))
    return "".join(out)


@dataclass
class Doc:
    blocks: list[tuple] = field(default_factory=list)

    def heading(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def para(self, *parts: Inline) -> None:
        self.blocks.append(("p", parts))

    def bullet(self, *parts: Inline) -> None:
        self.blocks.append(("li", parts))

    def table(self, header: list[str], rows: list[list]) -> None:
        self.blocks.append(("table", header, rows))

    def image(self, name: str, path: str) -> None:
        if not _FIGURE_NAME.match(path):
            raise ValueError(f"figure path {path!r} is not one of this report's figures")
        self.blocks.append(("img", name, path))

    # -- renderers ------------------------------------------------------------------------------
    def to_markdown(self) -> str:
        lines: list[str] = []
        prev = None
        for b in self.blocks:
            kind = b[0]
            if lines and not (kind == prev == "li"):
                lines.append("")
            if kind == "h":
                lines.append("#" * b[1] + " " + md_escape(b[2]))
            elif kind == "p":
                lines.append(_md_inline(b[1]))
            elif kind == "li":
                lines.append("- " + _md_inline(b[1]))
            elif kind == "table":
                lines.append("| " + " | ".join(md_escape(h) for h in b[1]) + " |")
                lines.append("|" + " --- |" * len(b[1]))
                for row in b[2]:
                    lines.append("| " + " | ".join(md_escape(c) for c in row) + " |")
            elif kind == "img":
                lines.append(f"![{md_escape(b[1])}]({b[2]})")
            prev = kind
        return "\n".join(lines) + "\n"

    def to_html(self, root: Path, title: str = "Certificate report") -> str:
        """A self-contained page; figures are read from `root` (this run's folder) and inlined."""
        body: list[str] = []
        in_list = False
        for b in self.blocks:
            kind = b[0]
            if in_list and kind != "li":
                body.append("</ul>")
                in_list = False
            if kind == "h":
                level = min(max(int(b[1]), 1), 6)
                body.append(f"<h{level}>{html.escape(_flat(b[2]))}</h{level}>")
            elif kind == "p":
                body.append(f"<p>{_html_inline(b[1])}</p>")
            elif kind == "li":
                if not in_list:
                    body.append("<ul>")
                    in_list = True
                body.append(f"<li>{_html_inline(b[1])}</li>")
            elif kind == "table":
                head = "".join(f"<th>{html.escape(_flat(h))}</th>" for h in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{html.escape(_flat(c))}</td>" for c in r) + "</tr>" for r in b[2])
                body.append(f"<table><tr>{head}</tr>{rows}</table>")
            elif kind == "img":
                data = base64.b64encode((root / b[2]).read_bytes()).decode()
                body.append(f'<p><img alt="{html.escape(_flat(b[1]))}" src="data:image/png;base64,{data}" '
                            'style="max-width:100%"></p>')  # fmt: skip
        if in_list:
            body.append("</ul>")
        style = ("body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
                 "td,th{border:1px solid #ccc;padding:3px 6px;font-size:13px}")  # fmt: skip
        return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n")  # fmt: skip
