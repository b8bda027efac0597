"""User text on a report: cleaned and shortened once, escaped by each renderer.

Point names, notes, the site and the operator are typed by people (or come from a total
station's file), so they may hold anything: markup (``<b>``, ``&``, ``]]>``), 10,000
characters without a blank, right-to-left text, bidirectional overrides that reorder what
follows them, NUL and other control characters. :func:`clean` makes such text safe to lay
out — it never changes the meaning of ordinary text — and the renderers escape it for their
own markup (HTML by Jinja2's autoescape, reportlab's XML-like paragraph markup by
:func:`core.report.pdf.paragraph_text`).
"""

from __future__ import annotations

import re
import unicodedata

#: Longest text kept for a name in a table, and for a free-text note, in characters.
NAME_LIMIT = 60
NOTE_LIMIT = 1500
ELLIPSIS = "…"

# Control characters (C0 except tab/newline, DEL, C1) and the bidirectional embedding,
# override and isolate controls: an unbalanced U+202E would reverse the rest of a line.
_CONTROL = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069\ufeff\ufffe\uffff]")
_SPACES = re.compile(r"[ \t\r\n\u2028\u2029]+")


def clean(value, limit: int = NOTE_LIMIT, *, keep_lines: bool = False) -> str:
    """``value`` as text that cannot break a layout: control characters removed (a NUL
    shows as nothing), blanks collapsed (line breaks kept with ``keep_lines``), normalized
    to NFC, and cut to ``limit`` characters with an ellipsis that says it was cut."""
    text = unicodedata.normalize("NFC", str(value if value is not None else ""))
    text = _CONTROL.sub("", text)
    if keep_lines:
        lines = [
            _SPACES.sub(" ", line).strip() for line in re.split(r"\r\n|[\r\n\u2028\u2029]", text)
        ]
        text = "\n".join(line for line in lines if line)
    else:
        text = _SPACES.sub(" ", text).strip()
    if len(text) > limit:
        text = text[: max(limit - 1, 0)].rstrip() + ELLIPSIS
    return text


def name(value) -> str:
    """A point, instrument or record name for a table cell."""
    return clean(value, NAME_LIMIT) or "—"


def has_right_to_left(text: str) -> bool:
    """Whether ``text`` holds right-to-left letters (Hebrew, Arabic, …)."""
    return any(unicodedata.bidirectional(c) in ("R", "AL") for c in text)
