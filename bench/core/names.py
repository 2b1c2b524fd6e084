"""The one rule for a run name: a `--name` given on the command line and a procedure's `procedure:`
name (the default run name is the UTC time and the procedure's name, so it must be a run name too).

Light on purpose (no yaml, no numpy): the CLI and the procedure reader both import it.
"""

from __future__ import annotations

RUN_NAME_MAX_BYTES = 200  # UTF-8 bytes; with the timestamp, a '-' and a '-NN' suffix a default name stays within 255
RUN_NAME_RULE = (
    f"1 to {RUN_NAME_MAX_BYTES} bytes (UTF-8) of letters, digits, '-', '_' and '.', "
    "not starting or ending with '.' or '-', no '..'"
)


def run_name_problem(name: str) -> str | None:
    """What is wrong with ``name`` as a run name (a directory in the runs directory, never a path); None if nothing."""
    if not name:
        return "an empty name"
    if len(name.encode("utf-8", "surrogatepass")) > RUN_NAME_MAX_BYTES:
        return f"a name of {len(name.encode('utf-8', 'surrogatepass'))} bytes, too long for a run name"
    if any(not (c.isalnum() or c in "-_.") for c in name):
        return "not a run name (a character other than letters, digits, '-', '_' and '.')"
    if name[0] in ".-" or name[-1] in ".-" or ".." in name:
        return "not a run name (starts or ends with '.' or '-', or holds '..')"
    return None
