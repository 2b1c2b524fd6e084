"""Where a command may write: one rule for every output option (docs/run-store.md, "Outputs").

1. An output never lands on one of the command's inputs, nor inside a run store (a directory
   holding ``run.sqlite``), nor as a directory of files beside run stores (the runs directory),
   nor on a path named ``-`` (that is no file: standard output is not an output here), whatever the flags say.
2. An existing file is replaced only if this tool wrote it and nobody changed it since: each
   directory the tool writes into keeps a small manifest (``.gyrobench-outputs.json``) of the
   files it wrote, with their size and modification time. ``--overwrite`` replaces any other
   existing file (still never an input, nor the manifest itself); a damaged manifest is refused.
3. Two output options of one command never name the same file (the second would replace the first).
4. Every output of a command is checked before the first one is written, so a refused command
   writes nothing. Files are written to a temporary name and renamed into place, so a full disk
   leaves the previous file, not half a new one.
"""

from __future__ import annotations

import codecs
import contextlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from bench.core.errors import InputError, Place

MANIFEST = ".gyrobench-outputs.json"
STORE_FILE = "run.sqlite"  # bench.data.store.STORE_FILE (not imported: this module must stay light)


@dataclass(frozen=True)
class Output:
    """One output option: a file, or a directory of ``files`` (relative names) the command writes."""

    option: str
    path: Path
    files: tuple[str, ...] | None = None  # None: the output is the file ``path`` itself

    def targets(self) -> list[Path]:
        return [self.path] if self.files is None else [self.path / f for f in self.files]


@dataclass
class OutputPlan:
    """Checked outputs of one command; ``record`` notes each written file in its directory's manifest."""

    outputs: list[Output] = field(default_factory=list)

    def record(self, *paths: Path) -> None:
        by_dir: dict[Path, list[Path]] = {}
        for p in paths:
            by_dir.setdefault(Path(p).parent, []).append(Path(p))
        for d, files in by_dir.items():
            manifest = _read_manifest(d)
            for f in files:
                st = f.stat()
                manifest[f.name] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
            atomic_write_text(d / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True))


def _read_manifest(directory: Path) -> dict:
    """The ledger of ``directory`` ({} where it has none); a damaged one is an input error naming it (exit 2)."""
    path = directory / MANIFEST
    try:
        data = json.loads(path.read_text())
    except OSError:  # none, or unreadable (a directory of that name, no permission): no file here is known as ours
        return {}
    except ValueError:
        data = None
    if not isinstance(data, dict):
        raise InputError(
            Place(str(path)),
            None,
            "a file that is not the JSON ledger of the files this tool wrote here",
            f"the ledger as the tool writes it, or no {MANIFEST} (then no file here counts as written by the tool)",
            "damaged output ledger",
        )
    return data


def written_by_us(path: Path) -> bool:
    """True if ``path`` is a file this tool wrote, unchanged since (size and mtime as recorded)."""
    entry = _read_manifest(path.parent).get(path.name)
    if not isinstance(entry, dict):
        return False
    try:
        st = path.stat()
    except OSError:
        return False
    return entry.get("size") == st.st_size and entry.get("mtime_ns") == st.st_mtime_ns


def _resolve(p: Path) -> Path:
    return Path(os.path.abspath(os.path.realpath(p)))


def _inside(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def _enclosing_store(p: Path) -> Path | None:
    for d in [p] + list(p.parents):
        if (d / STORE_FILE).is_file():
            return d
    return None


def check_outputs(outputs: list[Output], inputs: list[str | Path], overwrite: bool = False) -> OutputPlan:
    """Refuse (InputError, exit 2) any output that breaks the rule above; return the plan to record writes."""
    ins = []
    for i in inputs:
        r = _resolve(Path(i))
        if r.is_file() and r.name == STORE_FILE:
            r = r.parent  # a store named by its database file is the whole store
        ins.append(r)
    claimed: dict[Path, str] = {}
    for out in outputs:
        for target in out.targets():
            r = _resolve(target)
            if r in claimed and claimed[r] != out.option:
                raise InputError(
                    Place(str(target)),
                    out.option,
                    f"{target}, also given to {claimed[r]}",
                    f"a different path for {claimed[r]} and {out.option}",
                    "two outputs on one path (the second would replace the first)",
                )
            claimed.setdefault(r, out.option)
    for out in outputs:
        if str(out.path) == "-":
            raise InputError(
                Place("-"),
                out.option,
                "'-' (standard output is not supported)",
                "a file path",
                "would write a file literally named '-'",
            )
        if out.files is not None:
            base = _resolve(out.path)
            stores = sorted(d.name for d in base.iterdir() if (d / STORE_FILE).is_file()) if base.is_dir() else []
            if stores:
                raise InputError(
                    Place(str(out.path)),
                    out.option,
                    f"a runs directory holding run stores ({', '.join(stores[:3])}"
                    + (", …" if len(stores) > 3 else "")
                    + ")",
                    "a directory of its own (e.g. reports/NAME), not the runs directory",
                    "output among the run stores",
                )
            if base.exists() and not base.is_dir():
                raise InputError(
                    Place(str(out.path)),
                    out.option,
                    "an existing file",
                    "a directory (new or existing)",
                    "not a directory",
                )
        for target in out.targets():
            _check_one(out.option, target, ins, overwrite, need_parent=out.files is None)
    return OutputPlan(list(outputs))


def _check_one(option: str, target: Path, inputs: list[Path], overwrite: bool, need_parent: bool) -> None:
    r = _resolve(target)
    if r.name == MANIFEST:
        raise InputError(
            Place(str(target)),
            option,
            f"{target} (the ledger of the files this tool wrote in {r.parent})",
            f"any other file name: {MANIFEST} is the tool's own",
            "output on the output ledger",
        )
    for i in inputs:
        if r == i or (i.is_dir() and _inside(r, i)):
            what = "the input" if r == i else f"inside the input run store {i}"
            raise InputError(
                Place(str(target)),
                option,
                f"{target} ({what})",
                "a path that is not an input and not inside a run store",
                "would overwrite its input",
            )
    store = _enclosing_store(r.parent)
    if store is not None or r.name.startswith(STORE_FILE):
        raise InputError(
            Place(str(target)),
            option,
            f"a path inside the run store {store or r.parent}",
            "a path outside every run store (run stores hold only what the controller writes)",
            "output inside a run store",
        )
    if r.is_dir():
        raise InputError(Place(str(target)), option, "an existing directory", "a file path", "not a file")
    if r.exists() and not r.is_file():  # a device, FIFO or socket is never replaced by a renamed file
        raise InputError(
            Place(str(target)), option, "a device, FIFO or socket", "a regular file path", "not a regular file"
        )
    if r.exists() and not overwrite and not written_by_us(r):
        raise InputError(
            Place(str(target)),
            option,
            "an existing file this tool did not write (or that changed since)",
            f"a new path, or {option} with --overwrite to replace it",
            "refusing to overwrite",
        )
    parent = r.parent
    if need_parent and not parent.is_dir():
        raise InputError(
            Place(str(target)), option, f"no directory {parent}", "a path in an existing directory", "no such directory"
        )
    _read_manifest(parent)  # the ledger this write will be recorded in: refused now if damaged, before any write


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, flush it to disk, then rename it over ``path``.

    A full or read-only disk raises an InputError naming the file; the previous file (if any) stays.
    """
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as exc:
        _unlink(tmp)
        raise InputError(
            Place(str(path)),
            None,
            exc.strerror or str(exc),
            "a writable directory on a disk with free space",
            "cannot write the output",
        ) from None
    except BaseException:
        _unlink(tmp)
        raise


def _unlink(p: str | None) -> None:
    if p is None:
        return
    with contextlib.suppress(OSError):
        os.unlink(p)


def _undecodable_as_escapes(exc: UnicodeError) -> tuple[str, int]:
    """The ``encode`` error handler of text outputs: a byte of a file name that is not UTF-8 (held by
    Python as a lone surrogate, U+DC80…U+DCFF) is written as ``\\xNN``, any other lone surrogate as ``\\uNNNN``."""
    if not isinstance(exc, UnicodeEncodeError):
        raise exc
    bad = exc.object[exc.start : exc.end]
    return "".join(
        f"\\x{ord(c) - 0xDC00:02x}" if 0xDC80 <= ord(c) <= 0xDCFF else f"\\u{ord(c):04x}" for c in bad
    ), exc.end


codecs.register_error("gyrobench-escape", _undecodable_as_escapes)


def utf8(text: str) -> bytes:
    """``text`` as the UTF-8 every output holds. A run directory whose name is not valid UTF-8 is
    shown in reports, headers, CSVs and Parquet metadata with its odd bytes as ``\\xNN``."""
    return text.encode("utf-8", "gyrobench-escape")


def atomic_write_text(path: Path, text: str) -> None:
    """``atomic_write_bytes`` of ``text`` as UTF-8 (``utf8``)."""
    atomic_write_bytes(path, utf8(text))


# SQLite's unix VFS opens no path longer than 512 bytes (MAX_PATHNAME, with its NUL), and a store's
# longest file is its rollback journal; a default run name may gain a suffix (-2 … -101)
SQLITE_MAX_PATH = 511
LONGEST_STORE_FILE = STORE_FILE + "-journal"
NAME_SUFFIX_RESERVE = len("-101")


def make_report_dir(path: Path, outdir: Path, exist_ok: bool = True) -> None:
    """Create ``path`` (and its parents) inside the report directory ``outdir``; a failure is exit 2 naming
    ``-o/--output`` and ``outdir``."""
    try:
        path.mkdir(parents=True, exist_ok=exist_ok)
    except OSError as exc:
        raise InputError(
            Place(str(outdir)),
            "-o/--output",
            exc.strerror or str(exc),
            "a directory that can be created",
            "cannot create the report directory",
        ) from None


def check_run_dir(run_dir: Path) -> None:
    """A new run directory may not be inside another run store (``--runs RUN``), nor so deep that
    SQLite cannot open its store (checked before the directory is made: a refused run leaves nothing)."""
    store = _enclosing_store(_resolve(Path(run_dir)).parent)
    if store is not None:
        raise InputError(
            Place(str(run_dir)),
            "--runs",
            f"a directory inside the run store {store}",
            "a directory of run stores outside every run store (e.g. runs/)",
            "run inside a run store",
        )
    absolute = os.fsencode(os.path.abspath(run_dir))
    longest = len(absolute) + NAME_SUFFIX_RESERVE + len(os.sep + LONGEST_STORE_FILE)
    if longest > SQLITE_MAX_PATH:
        room = SQLITE_MAX_PATH - NAME_SUFFIX_RESERVE - len(os.sep + LONGEST_STORE_FILE)
        raise InputError(
            Place(os.fsdecode(absolute[:60]) + "…"),
            "--runs",
            f"a run directory path of {len(absolute)} bytes (absolute, with the run name)",
            f"--runs and --name with an absolute path of at most {room} bytes together "
            "(SQLite opens no longer store path)",
            "run directory path too long",
        )
