"""Text for a Markdown file, shown as written (the reports and the diagnosis summary write Markdown)."""

from __future__ import annotations

import html


def md_text(text: object) -> str:
    """Text for a Markdown file, shown as written: never read as HTML (``&``, ``<``, ``>`` become entities),
    so a serial, an operator's name or a path holding ``<script>`` is text in every Markdown viewer."""
    return html.escape(str(text), quote=False)


def md_cell(text: object) -> str:
    """``md_text`` for a table cell: a ``|`` in it does not end the cell."""
    return md_text(text).replace("|", "\\|")
