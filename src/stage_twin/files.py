"""Result files: the one place for how stage-twin writes to disk.

* ``jsonable`` / ``dumps_json`` / ``write_json``: strict JSON (NaN and inf
  become null; ``allow_nan=False`` everywhere).
* ``check_output_dir``: create an output folder and prove it writable
  *before* any work starts, so a bad ``--out`` costs no compute.
* ``atomic_write`` / ``atomic_path``: every file is written to a temporary
  file in its own folder and renamed over the target, so a crash or Ctrl-C
  leaves either the previous complete file or the new complete file, never
  half of one. A target that is a symbolic link is refused (a link planted in
  an output folder would otherwise redirect the write outside it).
* ``deferred_interrupt``: hold Ctrl-C while a group of files that belong
  together is rewritten, so they stay consistent with each other.
* ``read_toml`` (the user's input files) and ``check_run_name`` (a name that
  becomes a folder): one-line ``ParameterError`` for what cannot be used.

Every failure is an ``OutputError`` (a ``ParameterError``: the command line
prints it as one line naming the path and exits with 2).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .params import ParameterError

__all__ = [
    "OutputError",
    "atomic_path",
    "atomic_write",
    "check_output_dir",
    "check_path_text",
    "check_run_name",
    "check_writable_target",
    "deferred_interrupt",
    "dumps_json",
    "jsonable",
    "path_argument",
    "read_input_file",
    "read_toml",
    "write_json",
]

TEMP_SUFFIX = ".tmp"
"""Temporary files are ``.<name>.<random>.tmp`` beside their target: hidden, and
with a suffix no results loader globs for (``*.parquet``, ``*.csv``, ``*.json``)."""


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()
"""The process's umask, read once at import (reading it means setting it)."""


class OutputError(ParameterError):
    """An output path cannot be used; the message names it and says why."""


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python numbers and lists, and
    non-finite floats as None, so that ``json.dumps`` writes strict JSON
    (NaN becomes null: Python's strict parser and most tools reject bare NaN)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps_json(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (through ``jsonable``; never a bare NaN)."""
    return json.dumps(jsonable(obj), indent=indent, allow_nan=False)


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def check_writable_target(path: Path, what: str = "output") -> Path:
    """Refuse ``path`` if it is a symbolic link or a folder (a file is to be
    written there), or a path the system cannot take (a name too long); returns it."""
    path = Path(path)
    try:
        return _check_writable_target(path, what)
    except OSError as exc:
        raise OutputError(f"{what} {_show(path)}: {_why(exc)}") from None


def _check_writable_target(path: Path, what: str) -> Path:
    if path.is_symlink():
        raise OutputError(
            f"{what} {path} is a symbolic link (to {os.readlink(path)}); refusing to write "
            "through it: remove it or choose another folder"
        )
    if path.is_dir():
        raise OutputError(f"{what} {path} is a folder, not a file")
    return path


def check_output_dir(
    path: Path, what: str = "--out", allow_symlink: bool = True, targets: Iterable[str] = ()
) -> Path:
    """Create the folder ``path`` (and its parents) and prove it writable by
    creating and removing a temporary file in it; also refuse each file name
    in ``targets`` that is already a symbolic link or a folder there.
    ``allow_symlink=False``: ``path`` itself may not be a symbolic link (a
    folder the program makes inside the user's ``--out``). ``what`` names the
    input in the message. A path the system cannot take (a name longer than the
    file system allows) is refused likewise. Returns ``path``."""
    path = Path(path)
    try:
        return _check_output_dir(path, what, allow_symlink, targets)
    except OSError as exc:  # from a stat: ENAMETOOLONG, ELOOP, EACCES on a parent
        raise OutputError(f"{what} {_show(path)}: {_why(exc)}") from None


def _check_output_dir(path: Path, what: str, allow_symlink: bool, targets: Iterable[str]) -> Path:
    if path.is_symlink() and not allow_symlink:
        raise OutputError(
            f"{what} {path} is a symbolic link (to {os.readlink(path)}); refusing to write through it"
        )
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path} exists and is not a folder")
    for parent in path.parents:  # the nearest existing ancestor must be a folder
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{what} {path}: {parent} is a file, not a folder")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot create this folder ({_why(exc)})") from None
    try:
        fd, probe = tempfile.mkstemp(dir=path, prefix=".write-test.", suffix=TEMP_SUFFIX)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{what} {path} is not writable ({_why(exc)})") from None
    for name in targets:
        check_writable_target(path / name, f"{what} file")
    return path


@contextlib.contextmanager
def atomic_path(path: Path, what: str = "output") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without
    error, rename it over ``path`` (atomic on one file system), else remove it.
    For writers that want a path (pyarrow, matplotlib: give it the format
    explicitly, the temporary name ends in ``.tmp``). Refuses a symlinked target."""
    path = check_writable_target(Path(path), what)
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
        os.close(fd)
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot write in {path.parent} ({_why(exc)})") from None
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)  # replaces a symlink planted since the check, never follows it
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot write ({_why(exc)})") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def atomic_write(path: Path, data: str | bytes, what: str = "output") -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` through a temporary file and a
    rename (``atomic_path``); returns ``path``."""
    raw = data.encode() if isinstance(data, str) else data
    with atomic_path(path, what) as tmp, open(tmp, "wb") as fh:
        fh.write(raw)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(path)


def write_json(path: Path, obj: Any, what: str = "output") -> Path:
    """``atomic_write`` of the strict JSON of ``obj`` (``dumps_json``), with a final newline."""
    return atomic_write(path, dumps_json(obj) + "\n", what)


_holding = False
"""A ``deferred_interrupt`` block is running (an inner one then holds nothing of its own)."""


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold SIGINT (Ctrl-C) until the block is done, then raise the
    KeyboardInterrupt it would have raised: files rewritten together stay
    consistent. A no-op outside the main thread, inside another such block
    (the outermost raises, at its end), and where SIGINT is ignored (a
    process started so, e.g. a background job of a script, stays deaf to it)."""
    global _holding
    if (
        _holding
        or threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    ):
        yield
        return
    pending: list[Any] = []
    previous = signal.signal(signal.SIGINT, lambda sig, frame: pending.append(sig))
    _holding = True
    try:
        yield
    finally:
        _holding = False
        signal.signal(signal.SIGINT, previous)
    if pending:
        raise KeyboardInterrupt


MAX_INPUT_BYTES = 64 * 2**20
"""The largest input file (TOML) a command reads: 64 MiB (a sweep or tour file is
a few kB; the cap only stops a runaway read)."""


def read_input_file(path: Path, what: str, limit: int | None = None) -> bytes:
    """The bytes of the user's input file ``path``: a regular file (through
    symbolic links) of at most ``limit`` bytes (default ``MAX_INPUT_BYTES``).
    A FIFO, a device (``/dev/zero``), a socket, a folder, a missing or unreadable file, or a longer one is a
    one-line ``ParameterError`` naming ``what`` and the path; a FIFO is refused
    without waiting for a writer (opened non-blocking, checked by ``fstat``)."""
    import stat

    path = Path(path)
    limit = MAX_INPUT_BYTES if limit is None else limit
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise ParameterError(f"{what} {_show(path)} does not exist") from None
    except IsADirectoryError:
        raise ParameterError(f"{what} {_show(path)} is a folder, not a file") from None
    except OSError as exc:
        raise ParameterError(f"{what} {_show(path)}: cannot read it ({_why(exc)})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise ParameterError(f"{what} {_show(path)} is a folder, not a file")
        if not stat.S_ISREG(mode):
            kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device or socket"
            raise ParameterError(f"{what} {_show(path)} is {kind}, not a regular file")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(limit + 1)
    except OSError as exc:
        raise ParameterError(f"{what} {_show(path)}: cannot read it ({_why(exc)})") from None
    finally:
        os.close(fd)
    if len(data) > limit:
        raise ParameterError(
            f"{what} {_show(path)} is larger than {limit} bytes (the limit for an input file)"
        )
    return data


def _show(path: Path | str) -> str:
    """``path`` for a one-line message: control characters (a newline, an escape)
    and bytes that are not UTF-8 shown escaped, as Python writes them."""
    text = str(path)
    if text.isprintable():
        return text
    return repr(text)[1:-1]


MAX_NESTING = 32
"""The deepest nesting of arrays and tables an input file may have (ours need 3)."""


def _depth(obj: Any) -> int:
    """How deep lists and dicts nest in ``obj`` (without recursion)."""
    deepest, stack = 0, [(obj, 0)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, (list, dict)):
            deepest = max(deepest, level + 1)
            if deepest > MAX_NESTING:
                return deepest
            stack.extend((v, level + 1) for v in (item.values() if isinstance(item, dict) else item))
    return deepest


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """The table of the TOML file ``path`` (``read_input_file``: a regular file
    of at most ``MAX_INPUT_BYTES``; a UTF-8 byte-order mark is skipped); a
    missing, unreadable or non-UTF-8 file, bad TOML or TOML nested too deep
    for the parser is a one-line ``ParameterError`` naming ``what`` and the path."""
    import tomllib

    data = read_input_file(path, what)
    try:
        table = tomllib.loads(data.decode("utf-8-sig"))
        if _depth(table) > MAX_NESTING:
            raise RecursionError
        return table
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{what} {_show(path)} is not UTF-8 text (byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{what} {_show(path)} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ParameterError(
            f"{what} {_show(path)} nests arrays or tables more than {MAX_NESTING} deep"
        ) from None


def path_argument(text: str) -> Path:
    """A command-line path (``type=`` of argparse): not empty, which would mean
    the current folder."""
    import argparse

    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (give a folder or file name)")
    check_path_text(text, argparse.ArgumentTypeError)
    return Path(text)


def check_path_text(text: str, error: type[Exception] = ParameterError, what: str = "") -> str:
    """Refuse a path the result writers cannot take, before any work: bytes that
    are not UTF-8 (Parquet and CSV writers need UTF-8 names) and control
    characters (a newline, an escape) in it."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise error(
            f"{what}{_show(text)} is not UTF-8 (the result files' writers need UTF-8 paths)"
        ) from None
    if any(not c.isprintable() for c in text):
        raise error(f"{what}{_show(text)} holds a control character (a newline, a tab, an escape)")
    return text


def check_run_name(name: str, what: str) -> str:
    """Refuse a run's name that would not be one folder of its own under the
    results folder: empty, ``.`` or ``..``, or holding a path separator."""
    if not isinstance(name, str) or name.strip() in ("", ".", "..") or any(c in name for c in "/\\\0"):
        raise ParameterError(
            f"{what} {name!r} must be a non-empty name without '/' or '\\' (it names a results folder)"
        )
    if not name.isprintable():
        raise ParameterError(
            f"{what} {name!r} holds a control character or bytes that are not UTF-8 "
            "(it names a results folder)"
        )
    return name
