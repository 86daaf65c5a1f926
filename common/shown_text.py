"""Text from a file or an argument, made safe to show: one line, nothing that reorders or hides.

A string from a checkpoint's sidecar, a CLI argument or the environment ends up in report.md,
report.html and the terminal. Control characters would break a line or a table; Unicode format
characters (category Cf: the bidirectional overrides and isolates U+202A-U+202E and U+2066-U+2069,
the marks U+200E/U+200F/U+061C, zero-width characters) would let `evil\u202egnp.exe` display as
something it is not. Both become visible: controls a space, format characters `<U+XXXX>`.
"""

from __future__ import annotations

import re
import unicodedata

_CONTROLS = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]+")


def shown(text) -> str:
    """`text` (any value, via str) as one line with every Unicode format character written out. O(len)."""
    flat = _CONTROLS.sub(" ", str(text))
    if flat.isascii():
        return flat
    return "".join(f"<U+{ord(c):04X}>" if unicodedata.category(c) == "Cf" else c for c in flat)


_MD_SPECIAL = re.compile(r"([\\`*_\[\]<>!|~{}#])")


def md_escape(text) -> str:
    """`text` shown (above), with every markdown and HTML special character backslash-escaped, so
    a string from a file stays text in a markdown page (no heading, link, image or raw tag). O(len)."""
    return _MD_SPECIAL.sub(r"\\\1", shown(text))


def first_line(e: BaseException, limit: int = 200) -> str:
    """An exception's first line of text, shown (above) and cut to `limit`; its type's name when it has none."""
    text = str(e).strip()
    return shown(text.splitlines()[0])[:limit] if text else type(e).__name__
