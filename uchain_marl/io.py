"""Atomic file writes: a reader sees the old file or the new one, never a half-written one.

Every file the package writes whole (run records, summaries, traces, configurations,
reports) goes through :func:`open_atomic`: the data goes to a temporary file in the
target's folder, is flushed to disk (``fsync``) and renamed over the target
(``os.replace``, atomic within one file system). The temporary file is created with
``os.open(..., 0o666)``, so the kernel applies the process's umask and the result has
the mode a plain ``open`` would give it (0644 under the usual umask 022).

``durable=False`` skips the ``fsync`` (a few milliseconds a file): the rename stays
atomic for the processes reading the file, but a power cut may leave a file that
the new name holds without its data. Only for files whose readers check them and
redo a damaged one (the evaluation's run records).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

#: permissions asked for a new file; the umask takes its bits away, as for ``open``
NEW_FILE_MODE = 0o666
#: random bytes in a temporary file's name (hex-encoded)
TEMP_NAME_BYTES = 8


def _create_temp(folder: Path, name: str) -> tuple[int, Path]:
    """A new, exclusively created temporary file beside ``name`` in ``folder``."""
    while True:
        tmp = folder / f".{name}.{secrets.token_hex(TEMP_NAME_BYTES)}.tmp"
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, NEW_FILE_MODE), tmp
        except FileExistsError:
            continue


@contextmanager
def open_atomic(path: str | Path, mode: str = "w", durable: bool = True) -> Iterator[IO[Any]]:
    """A file handle whose contents replace ``path`` when the block ends without an error.

    ``mode`` is ``"w"`` (text, UTF-8, no newline translation) or ``"wb"``; ``durable``:
    on disk before the rename (see the module docstring). The parent folders are
    created. On an error the temporary file is removed and ``path`` is untouched.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode: must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path.parent, path.name)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8", "newline": ""} if mode == "w" else {})) as fh:
            yield fh
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Replace ``path`` with ``data`` atomically; returns the path."""
    with open_atomic(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str, durable: bool = True) -> Path:
    """Replace ``path`` with ``text`` (UTF-8) atomically; returns the path."""
    with open_atomic(path, "w", durable) as fh:
        fh.write(text)
    return Path(path)


def write_json_atomic(path: str | Path, data: Any, indent: int | None = 1, durable: bool = True) -> Path:
    """Replace ``path`` with ``data`` as JSON (one trailing newline) atomically; returns the path.

    ``indent=None`` writes one line (and encodes in C: much faster for large records).
    """
    return write_text_atomic(path, json.dumps(data, indent=indent) + "\n", durable)
