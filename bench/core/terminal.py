"""The Rich consoles of the bench: every piece of text is printed as written, never parsed.

Markup and emoji codes are off on every console the bench prints through (``plain_console``): a
run name, a path, a YAML key, a CSV column or an instrument's reply holding ``[/x]``, ``[bold]``
or ``:x:`` is shown as it is. Styles are given as spans of ``rich.text.Text`` (``labelled``) or as
``style=`` arguments, never as markup in a string.
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.text import Text


def plain_console(**kwargs: Any) -> Console:
    """A Rich console that parses no markup and no emoji codes in the strings it prints."""
    return Console(markup=False, emoji=False, **kwargs)


def printable(text: object) -> str:
    """``text`` as written, but for what no terminal can print: a lone surrogate (a file name's
    undecodable byte, a YAML ``"\\ud83d"`` escape) is shown as its escape instead of failing the write."""
    text = str(text)
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


def labelled(label: str, style: str, text: object) -> Text:
    """``label`` in ``style``, a space, then ``text`` exactly as written (``error: …``, ``warning: …``)."""
    return Text.assemble((label, style), " ", printable(text))
