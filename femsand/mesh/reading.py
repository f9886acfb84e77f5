"""Reading mesh files with meshio, quietly: one attempt per format the file's extension
allows, and one clear error naming the file, the formats tried and meshio's reasons.

meshio prints while it reads (warnings of the gmsh reader, and on failure its own
error line before calling ``sys.exit``); femsand captures that output and turns a
failure into a :class:`~femsand.errors.MeshError`.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

from femsand.errors import MeshError

__all__ = ["read_mesh_file"]


def _attempt(path: Path, fmt: str):
    """``meshio.read`` in one format: (mesh, None) or (None, reason)."""
    import meshio

    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            return meshio.read(path, file_format=fmt), None
    except (Exception, SystemExit) as exc:  # meshio raises many types, even SystemExit
        printed = " ".join(
            line.strip()
            for line in out.getvalue().splitlines()
            if line.strip() and not line.startswith("Error: Couldn't read")
        )
        if isinstance(exc, SystemExit):
            return None, printed or f"not a valid {fmt} file"
        reason = str(exc).strip() or type(exc).__name__
        return None, f"{reason} ({printed})" if printed else reason


def read_mesh_file(path: str | os.PathLike):
    """Read ``path`` with meshio in every format its extension may be.

    Returns
    -------
    meshio.Mesh

    Raises
    ------
    MeshError
        For a missing file, an extension meshio does not know, or a file no format
        reads (the message lists each format tried with meshio's reason).  Nothing is
        printed.
    """
    import meshio

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file not found: {path}")
    table = meshio.extension_to_filetypes
    double = "".join(path.suffixes[-2:]).lower()  # .vol.gz, .post.gz, ...
    formats = table.get(double) or table.get(path.suffix.lower())
    if not formats:
        known = ", ".join(sorted(meshio.extension_to_filetypes))
        raise MeshError(
            f"cannot read mesh file {path}: unknown extension {path.suffix!r} "
            f"(meshio reads {known})"
        )
    reasons = []
    for fmt in formats:
        mesh, reason = _attempt(path, fmt)
        if mesh is not None:
            return mesh
        reasons.append(f"as {fmt}: {reason}")
    raise MeshError(f"cannot read mesh file {path} ({'; '.join(reasons)})")
