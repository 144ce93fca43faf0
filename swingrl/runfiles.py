"""The files of a results or run folder, written the one way every command writes them.

* the run lock: ``OUT/.lock``, held (``flock``) by the one process writing to ``OUT``; a second one is refused in
  one line. The kernel releases it however the holder ends; a holder that ends normally also removes the file,
  so a finished folder holds only its results;
* JSON Lines: appended one flushed line at a time, after cutting a partial last line (a kill mid-write loses at
  most the line being written, and the next record starts on a line of its own);
* JSON-safe values: tuples as lists, paths and anything else JSON lacks as strings, and optionally non-finite
  floats as the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"`` (strict JSON has none).
"""

from __future__ import annotations

import fcntl
import json
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

LOCK_FILE = ".lock"  # in a results directory: held by the run writing to it


class RunLocked(RuntimeError):
    """Another process is writing to the results directory."""


@contextmanager
def locked(out: Path, command: str = "swingrl eval") -> Iterator[None]:
    """Hold ``OUT/.lock`` for the run (RunLocked if another process holds it); removed when the run ends."""
    path = Path(out) / LOCK_FILE
    while True:
        lock = open(path, "a")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            raise RunLocked(f"another `{command}` is writing to {out} (it holds {path}); wait for it to end or "
                            "choose another --out") from None
        try:
            if os.fstat(lock.fileno()).st_ino == os.stat(path).st_ino:
                break  # the file at the path is the one locked (not one a finishing holder just removed)
        except FileNotFoundError:
            pass
        lock.close()
    try:
        yield
    finally:
        path.unlink(missing_ok=True)  # while still holding it: a waiting opener sees another inode and retries
        lock.close()


def open_for_append(path: Path) -> TextIO:
    """Open for appending after cutting a partial last line, so the next record starts on a line of its own."""
    if path.exists():
        data = path.read_bytes()
        complete = data.rfind(b"\n") + 1
        if complete != len(data):
            os.truncate(path, complete)
    return open(path, "a", encoding="utf-8")


def append_line(file: TextIO, obj: dict) -> None:
    file.write(json.dumps(obj) + "\n")
    file.flush()  # a kill -9 loses at most the line being written


def jsonable(value, nonfinite_as_strings: bool = False):
    """``value`` as JSON data: dicts (keys as strings), lists, numbers, strings, booleans and None as they are,
    tuples as lists, anything else (a path, an enum) as its ``str``; non-finite floats kept (Python's JSON writes
    NaN) or, with ``nonfinite_as_strings``, as "NaN", "Infinity", "-Infinity"."""
    if isinstance(value, float):
        if nonfinite_as_strings and not math.isfinite(value):
            return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
        return value
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, dict):
        return {str(k): jsonable(v, nonfinite_as_strings) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v, nonfinite_as_strings) for v in value]
    return str(value)
