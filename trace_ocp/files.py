"""Writing output files whole or not at all: exports, JSON results, plots.

Each file is written to a temporary file in its target directory, flushed to disk and renamed
over the target (:func:`os.replace`, atomic on POSIX), so a failure — a full disk, an I/O error,
Ctrl-C — leaves the previous file (or none) and never a truncated one, and gives one
``ValueError`` naming the flag and the file. A target that exists but is not a regular file
(``/dev/stdout``, ``/dev/full``, a FIFO) is written in place: a device cannot be renamed over,
and its write errors (``/dev/full``: no space left) are reported the same way.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

Writer = Callable[[BinaryIO], None]
# Bytes of randomness in a temporary file's name (hex-encoded).
TMP_TOKEN_BYTES = 4


def _error(flag: str, path: Path, exc: OSError) -> ValueError:
    reason = exc.strerror or str(exc) or type(exc).__name__
    return ValueError(f"{flag}: cannot write {path}: {reason}")


def _is_special(path: Path, flag: str) -> bool:
    """True for an existing target that is not a regular file (a device, a FIFO)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return False
    except OSError as exc:
        raise _error(flag, path, exc) from None
    if stat.S_ISDIR(mode):
        raise ValueError(f"{flag}: cannot write {path}: it is a directory")
    return not stat.S_ISREG(mode)


def write_files(outputs: Sequence[tuple[str | os.PathLike, Writer]], *, flag: str) -> None:
    """Write every ``(path, writer)``: all temporary files first, then all renames, so that a
    failure while writing leaves every target as it was. ``writer`` gets a binary file."""
    pending: list[tuple[Path, Path]] = []
    try:
        for target, writer in outputs:
            path = Path(target)
            if _is_special(path, flag):
                try:
                    with open(path, "wb") as fh:
                        writer(fh)
                except OSError as exc:
                    raise _error(flag, path, exc) from None
                continue
            final = Path(os.path.realpath(path))  # a symlink keeps pointing at the new file
            tmp = final.with_name(f".{final.name}.{secrets.token_hex(TMP_TOKEN_BYTES)}.tmp")
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except OSError as exc:
                raise _error(flag, path, exc) from None
            pending.append((tmp, final))
            try:
                with os.fdopen(fd, "wb") as fh:
                    writer(fh)
                    fh.flush()
                    os.fsync(fh.fileno())
            except OSError as exc:
                raise _error(flag, path, exc) from None
        for tmp, final in pending:
            try:
                os.replace(tmp, final)
            except OSError as exc:
                raise _error(flag, final, exc) from None
        pending.clear()
    finally:
        for tmp, _ in pending:
            tmp.unlink(missing_ok=True)


def write_file(path: str | os.PathLike, writer: Writer, *, flag: str) -> None:
    """:func:`write_files` for one file."""
    write_files([(path, writer)], flag=flag)


def write_text(path: str | os.PathLike, text: str, *, flag: str) -> None:
    """``text`` (UTF-8) to ``path``, whole or not at all."""
    data = text.encode()
    write_file(path, lambda fh: fh.write(data), flag=flag)


def save_figure(fig: Any, path: str | os.PathLike, *, flag: str, **savefig: Any) -> Path:
    """A matplotlib figure as PNG at exactly ``path`` (no suffix appended), whole or not at
    all; ``savefig`` keywords go to :meth:`Figure.savefig`."""
    write_file(path, lambda fh: fig.savefig(fh, format="png", **savefig), flag=flag)
    return Path(path)
