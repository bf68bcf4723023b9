"""Output locations: checked before any work starts, so a bad path fails at once and cleanly."""

from __future__ import annotations

import os
from pathlib import Path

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
