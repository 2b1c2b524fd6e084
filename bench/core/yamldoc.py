"""Safe YAML loading that keeps the line and column of every key: a ``Document``.

Only the standard scalar tags are read, numbers only as plain decimals (no 0x, 010, 1_000 or 1:30), no
alias that contains itself, and no document past its size or node limits; every refusal is an InputError
naming ``file:line:column`` and the key. ``bench.core.schema`` validates a Document against a schema.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bench.core.errors import InputError, Place
from bench.core.inputs import decode_utf8, is_plain_decimal, read_bounded

MAX_INPUT_BYTES = 1_000_000
MAX_NODES = 200_000
MAX_NUMBER = 1e15  # numbers beyond this are typing errors, not quantities (and lose float precision)

Marks = dict[tuple, tuple[int, int]]


@dataclass
class Document:
    """Loaded YAML data plus where each path came from."""

    data: Any
    marks: Marks
    file: str
    text: str

    def place(self, path: tuple) -> Place:
        while path and path not in self.marks:
            path = path[:-1]
        line, col = self.marks.get(path, (None, None))
        return Place(self.file, line, col)


def read_text(path: str | Path, what: str) -> str:
    """Read a small text input (a regular file of at most MAX_INPUT_BYTES, UTF-8; bench.core.inputs)."""
    return decode_utf8(read_bounded(path, f"{what} file", MAX_INPUT_BYTES), str(path))


def load_yaml(text: str, file: str) -> Document:
    """Parse YAML safely (no tags beyond the standard ones, no object construction)."""
    if len(text) > MAX_INPUT_BYTES:
        raise InputError(Place(file), None, f"{len(text)} characters", f"at most {MAX_INPUT_BYTES}")
    loader = None
    try:
        loader = yaml.SafeLoader(text)
        root = loader.get_single_node()
    except yaml.reader.ReaderError as exc:
        line = text[: exc.position].count("\n") + 1
        col = exc.position - (text.rfind("\n", 0, exc.position) + 1) + 1
        raise InputError(
            Place(file, line, col),
            None,
            f"character U+{exc.character:04X}",
            "printable text",
            "YAML cannot contain this character",
        ) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line, col = (mark.line + 1, mark.column + 1) if mark else (None, None)
        raise InputError(
            Place(file, line, col), None, exc.problem or "unparseable text", "valid YAML", "YAML syntax error"
        ) from None
    except yaml.YAMLError as exc:
        raise InputError(Place(file), None, str(exc), "valid YAML", "YAML error") from None
    finally:
        if loader is not None:
            loader.dispose()
    if root is None:
        raise InputError(Place(file, 1, 1), None, "an empty document", "a YAML mapping")
    marks: Marks = {}
    counter = [0]
    open_nodes: set[int] = set()  # collections being built: an alias back to one is a cycle

    def build(node: yaml.Node, path: tuple) -> Any:
        if id(node) in open_nodes:
            raise InputError(
                Place(file, node.start_mark.line + 1, node.start_mark.column + 1),
                ".".join(map(str, path)) or None,
                "an alias that contains itself",
                "a finite document",
            )
        if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
            open_nodes.add(id(node))
            try:
                return _build(node, path)
            finally:
                open_nodes.discard(id(node))
        return _build(node, path)

    def _build(node: yaml.Node, path: tuple) -> Any:
        counter[0] += 1
        if counter[0] > MAX_NODES:
            raise InputError(
                Place(file, node.start_mark.line + 1, node.start_mark.column + 1),
                ".".join(map(str, path)) or None,
                f"more than {MAX_NODES} nodes (alias expansion?)",
                "a document of ordinary size",
            )
        marks.setdefault(path, (node.start_mark.line + 1, node.start_mark.column + 1))
        if isinstance(node, yaml.MappingNode):
            out: dict = {}
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode):
                    raise InputError(
                        Place(file, key_node.start_mark.line + 1, key_node.start_mark.column + 1),
                        None,
                        "a complex key",
                        "plain string keys",
                    )
                key = _scalar(key_node, file, path)
                if not isinstance(key, str):
                    key = str(key)
                if key in out:
                    raise InputError(
                        Place(file, key_node.start_mark.line + 1, key_node.start_mark.column + 1),
                        dotted(path + (key,)),
                        "a duplicate key",
                        "each key once",
                    )
                marks[path + (key,)] = (key_node.start_mark.line + 1, key_node.start_mark.column + 1)
                out[key] = build(value_node, path + (key,))
            return out
        if isinstance(node, yaml.SequenceNode):
            return [build(item, path + (i,)) for i, item in enumerate(node.value)]
        return _scalar(node, file, path)

    return Document(build(root, ()), marks, file, text)


_STANDARD_TAGS = {
    "tag:yaml.org,2002:str",
    "tag:yaml.org,2002:int",
    "tag:yaml.org,2002:float",
    "tag:yaml.org,2002:bool",
    "tag:yaml.org,2002:null",
}


# what docs/procedure-format.md calls a plain decimal is the rule every reader holds numbers to
# (bench.core.inputs.PLAIN_DECIMAL); YAML 1.1 also resolves 0x10, 010, 0b1, 1_000 and 1:30 as numbers, which are
# typing slips in a procedure, so those are refused rather than read: on top of the rule, YAML refuses a
# leading zero (010 is octal to it), and spells its non-finite floats .inf and .nan
_YAML_LEADING_ZERO = re.compile(r"[-+]?0[0-9]")
_YAML_NON_FINITE = re.compile(r"[-+]?\.(inf|Inf|INF)|\.(nan|NaN|NAN)")


def _plain_yaml_number(text: str) -> bool:
    return (
        is_plain_decimal(text) and text == text.strip() and not _YAML_LEADING_ZERO.match(text)
    ) or _YAML_NON_FINITE.fullmatch(text) is not None


# YAML 1.1 resolves a float only with a dot: a plain ``1e6`` or ``2E-3`` is a string to it, though a number to
# anyone writing it (and to YAML 1.2); such a plain scalar is kept as SciNumber, read as a number where one is expected
_SCI_NO_DOT = re.compile(r"^[-+]?(0|[1-9][0-9]*)[eE][-+]?[0-9]+$")


class SciNumber(str):
    """A plain (unquoted) scalar in scientific notation without a dot: a string to YAML 1.1, a number to the schema."""


def _scalar(node: yaml.ScalarNode, file: str, path: tuple) -> Any:
    place = Place(file, node.start_mark.line + 1, node.start_mark.column + 1)
    if node.tag not in _STANDARD_TAGS:
        raise InputError(place, dotted(path) or None, f"tag {node.tag}", "plain scalars (no YAML tags)")
    if node.tag == "tag:yaml.org,2002:null":
        return None
    if node.tag == "tag:yaml.org,2002:bool":
        return node.value.lower() in ("true", "yes", "on")
    if node.tag in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float") and ":" in node.value:
        raise InputError(
            place,
            dotted(path) or None,
            node.value,
            "a plain number (YAML 1.1 reads digits with colons as base 60; write a list as [1, 30] "
            "or a range as {range: {start: 1, stop: 30, step: 1}})",
            "ambiguous number",
        )
    if node.tag in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float") and not _plain_yaml_number(node.value):
        raise InputError(
            place,
            dotted(path) or None,
            node.value,
            "a plain decimal number such as 16, -40 or 0.5 (no 0x/0o/0b prefixes, leading zeros "
            "or digit-group underscores)",
            "not a plain decimal number",
        )
    if node.tag == "tag:yaml.org,2002:int":
        digits = node.value
        if len(digits.lstrip("+-")) > 30:
            raise InputError(
                place,
                dotted(path) or None,
                f"a number of {len(digits)} digits",
                f"a number of magnitude at most {MAX_NUMBER:g}",
                "number too large",
            )
        return int(digits)
    if node.tag == "tag:yaml.org,2002:float":
        v = node.value.lower()
        if v in (".inf", "+.inf"):
            return math.inf
        if v == "-.inf":
            return -math.inf
        if v == ".nan":
            return math.nan
        return float(v)
    if node.tag == "tag:yaml.org,2002:str" and node.style is None and _SCI_NO_DOT.match(node.value):
        return SciNumber(node.value)
    return node.value


def did_you_mean(word: Any, known) -> str:
    """' (did you mean 'x'?)' for the closest known word, or '' when none is close (difflib)."""
    close = difflib.get_close_matches(str(word), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def dotted(path: tuple) -> str:
    """A key path as errors name it: ``dut.channels[3].serial``."""
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (("." if out else "") + str(p))
    return out
