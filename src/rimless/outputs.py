"""Output files: the checked output directory, atomic writes, CSV/JSON, and the number format.

* :func:`prepare_output_dir` checks an output location before any work starts, so a bad path
  fails at once and cleanly.
* Every file the project writes goes through :func:`atomic_path`: the writer fills a temporary
  file in the same directory (``.NAME.XXXXXXXX.tmpSUFFIX``, the suffix kept so that matplotlib,
  imageio and numpy pick the format from it), which is renamed over ``path`` by ``os.replace``
  once it is complete and removed if the writer fails.  A reader, or a crash, sees the old file
  or the new one, never half a file.  :func:`atomic_write_text`, :func:`atomic_write_bytes`,
  :func:`write_json` and :func:`write_csv` are the common cases.
* :func:`fmt` is how reports print a number: ``"n/a"`` for a missing (None) or non-finite one.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from rimless.params import ParameterError


def prepare_output_dir(out: str | Path, option: str = "--out") -> Path:
    """Create ``out`` if needed and check that it is a writable directory.

    Raises :class:`~rimless.params.ParameterError` (one line naming ``option``) otherwise."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{option} {out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ParameterError(f"{option} {out}: cannot create directory ({e.strerror})") from None
    if not os.access(out, os.W_OK):
        raise ParameterError(f"{option} {out}: directory is not writable")
    return out


@contextlib.contextmanager
def atomic_path(path: str | Path, *, fsync: bool = False) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed over ``path`` on success.

    The name is unique per call (concurrent writers of the same file do not collide) and
    starts with a dot.  ``fsync``: flush the file to disk before the rename (crash safety of
    stored results, not only atomicity).  On an exception the temporary file is removed and
    ``path`` is left as it was."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json(path: str | Path, obj: Any, **dumps_kwargs: Any) -> None:
    """``obj`` as indented JSON with a final newline, atomically (``dumps_kwargs`` go to
    :func:`json.dumps`, e.g. ``default=str``)."""
    atomic_write_text(path, json.dumps(obj, indent=2, **dumps_kwargs) + "\n")


def _csv_cell(v: Any) -> Any:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.10g}" if isinstance(v, float) else v


def write_csv(path: str | Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A CSV with ``header``, atomically; floats with 10 significant digits, None/NaN as empty
    cells."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([_csv_cell(v) for v in r])
    atomic_write_text(path, buf.getvalue())


def fmt(x: float | None, spec: str = ".3f") -> str:
    """``x`` formatted by ``spec``; ``"n/a"`` when it is None or not finite."""
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:{spec}}"


__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "fmt",
           "prepare_output_dir", "write_csv", "write_json"]
