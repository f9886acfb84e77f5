"""Output files that are never half written: atomic replacement, and checks that an
output path can be written before any work starts.

Every file a run writes (VTU frames, the PVD collection, the history CSV, the
checkpoint) is written to a temporary name beside its target and renamed over it
when complete.  A failure while writing (a full disk, a vanished folder, an
interruption) removes the temporary file and leaves the previous version of the
target, complete, in place.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from femsand.errors import InputError, OutputError

__all__ = ["atomic_path", "atomic_write_text", "check_writable"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Give a temporary path to write ``path``'s new content to; rename it over ``path``
    when the block completes, remove it when the block raises (anything, Ctrl-C too).

    Raises
    ------
    OutputError
        When writing or renaming fails with an ``OSError`` (a full disk, a read-only
        folder), naming ``path`` and the reason; ``path`` keeps its previous content.

    Examples
    --------
    >>> with atomic_path(folder / "a.txt") as tmp:  # doctest: +SKIP
    ...     tmp.write_text("complete or absent")
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            reason = exc.strerror or str(exc)
            raise OutputError(f"writing {path} failed: {reason}", str(path), reason) from exc
        raise


def atomic_write_text(path: str | os.PathLike, text: str, durable: bool = False) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`), line ends as
    given; ``durable=True`` also flushes it to the disk (fsync) before the rename."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        f.write(text)
        if durable:
            f.flush()
            os.fsync(f.fileno())


def check_writable(path: str | os.PathLike, what: str, folder: bool = False) -> None:
    """Make sure ``path`` (a file, or a folder with ``folder=True``) can be created and
    written, before any work: create its folder and write and remove a probe file.

    Raises
    ------
    InputError
        Naming the path and the reason (a file where a folder must be, no permission,
        a read-only file system, ...).
    """
    path = Path(path)
    where = path if folder else path.parent
    try:
        if path.exists() and folder != path.is_dir():
            kind = "a file" if path.is_file() else "a folder"
            raise InputError(f"{what} {path}: {kind} of that name is in the way")
        where.mkdir(parents=True, exist_ok=True)
        probe = where / f".femsand-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except InputError:
        raise
    except OSError as exc:
        raise InputError(f"{what} {path} cannot be written: {exc.strerror or exc}") from exc
