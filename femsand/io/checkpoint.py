"""Checkpoint files: a dict of arrays saved as ``.npz``, written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from femsand.errors import InputError

__all__ = ["save_checkpoint", "load_checkpoint", "check_writable"]


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """Save a dict of arrays and scalars as ``.npz``, atomically (temporary name, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **state)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:
        raise InputError(f"cannot read checkpoint {path}: {exc}") from exc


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
