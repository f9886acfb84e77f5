"""Gridded ground: an elevation raster (ESRI ASCII grid) as a triangle mesh of its cell
centres and the support on it.

Each square of four valid cell centres is split into two triangles, so the mesh's nodes
are the cell centres and the support is the raster itself, node by node: nothing is
interpolated.  Nodata cells (and any cell not in a full square of valid ones) are left
out; the mesh's boundary is the edge of the valid data.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from skfem import MeshTri

from femsand.errors import InputError

if TYPE_CHECKING:
    from femsand.mesh.domain import BoundarySpec, Domain

__all__ = ["Grid", "read_esri_ascii", "grid_mesh", "grid_domain"]

_HEADER = ("ncols", "nrows", "xllcorner", "yllcorner", "cellsize")


@dataclass(frozen=True)
class Grid:
    """A raster of elevations on square cells.

    Attributes
    ----------
    z : ndarray (nrows, ncols)
        Elevations, row 0 the northern edge; NaN where the raster has no data.
    x0, y0 : float
        Coordinates of the lower-left corner of the lower-left cell.
    cellsize : float
        Side of a cell.
    """

    z: np.ndarray
    x0: float
    y0: float
    cellsize: float

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates of the cell centres, ``x`` (ncols,) and ``y`` (nrows,)."""
        nr, nc = self.z.shape
        x = self.x0 + (np.arange(nc) + 0.5) * self.cellsize
        y = self.y0 + (nr - 1 - np.arange(nr) + 0.5) * self.cellsize
        return x, y


def read_esri_ascii(path) -> Grid:
    """Read an ESRI ASCII grid (``.asc``): the header ``ncols``, ``nrows``,
    ``xllcorner`` / ``xllcenter``, ``yllcorner`` / ``yllcenter``, ``cellsize`` and an
    optional ``NODATA_value``, then the rows from north to south.

    Raises
    ------
    InputError
        For a file that cannot be read, a header without those entries, a cell size
        that is not positive, or values that do not fill the grid.
    """
    path = Path(path)
    try:
        text = path.read_text().split("\n")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the grid {path}: {exc}") from exc
    header, rows = {}, 0
    for line in text:
        parts = line.split()
        if len(parts) == 2 and parts[0][0].isalpha():
            header[parts[0].lower()] = parts[1]
            rows += 1
        else:
            break
    for centre, corner in (("xllcenter", "xllcorner"), ("yllcenter", "yllcorner")):
        if centre in header and corner not in header and "cellsize" in header:
            header[corner] = str(float(header[centre]) - 0.5 * float(header["cellsize"]))
    missing = [k for k in _HEADER if k not in header]
    if missing:
        raise InputError(f"the grid {path} lacks the header entries {missing}")
    try:
        nc, nr = int(header["ncols"]), int(header["nrows"])
        x0, y0 = float(header["xllcorner"]), float(header["yllcorner"])
        cell = float(header["cellsize"])
        values = np.array(" ".join(text[rows:]).split(), dtype=float)
        nodata = float(header["nodata_value"]) if "nodata_value" in header else None
    except ValueError as exc:
        raise InputError(f"the grid {path} has a value that is not a number: {exc}") from exc
    if not (np.isfinite(cell) and cell > 0):
        raise InputError(f"the grid {path} has the cell size {cell!r}, not a positive number")
    if values.size != nc * nr:
        raise InputError(
            f"the grid {path} holds {values.size} values, not ncols x nrows = {nc} x {nr}"
        )
    z = values.reshape(nr, nc)
    if nodata is not None:
        z = np.where(z == nodata, np.nan, z)
    return Grid(z, x0, y0, cell)


def grid_mesh(grid: Grid) -> tuple[MeshTri, np.ndarray]:
    """The triangle mesh of the valid cell centres of ``grid`` and the elevation at its
    nodes: every square of four valid centres makes two triangles (split along the
    same diagonal everywhere).

    Raises
    ------
    InputError
        If no square of four valid cells exists.
    """
    valid = np.isfinite(grid.z)
    quad = valid[:-1, :-1] & valid[1:, :-1] & valid[:-1, 1:] & valid[1:, 1:]
    if not quad.any():
        raise InputError("the grid has no square of four cells with data: nothing to mesh")
    used = np.zeros_like(valid)
    for dr, dc in ((0, 0), (1, 0), (0, 1), (1, 1)):
        used[dr : dr + quad.shape[0], dc : dc + quad.shape[1]] |= quad
    index = np.full(valid.shape, -1)
    index[used] = np.arange(np.count_nonzero(used))
    rows, cols = np.nonzero(used)
    x, y = grid.centres()
    qr, qc = np.nonzero(quad)
    a, b = index[qr, qc], index[qr, qc + 1]
    c, d = index[qr + 1, qc], index[qr + 1, qc + 1]
    t = np.hstack([np.vstack([a, c, b]), np.vstack([b, c, d])])
    mesh = MeshTri(np.vstack([x[cols], y[rows]]), t)
    return mesh, grid.z[rows, cols]


def grid_domain(
    path: str | os.PathLike, open: BoundarySpec = None, wall: BoundarySpec = None
) -> tuple[Domain, np.ndarray]:
    """The :class:`~femsand.mesh.domain.Domain` of an ESRI ASCII elevation grid and its
    support: ``(domain, h0)``, the nodes at the valid cell centres
    (:func:`grid_mesh`), ``open`` / ``wall`` as for :class:`Domain` (the whole edge of
    the data is open by default).

    Examples
    --------
    The West Bijou gully, 3 m cells in UTM coordinates at 1680-1725 m, shipped with
    femsand:

    >>> import femsand as fs
    >>> dom, h0 = fs.grid_domain(fs.bundled_mesh("west_bijou_gully"))
    >>> dom.ntriangles, round(float(h0.min())), round(float(h0.max()))
    (1928, 1681, 1725)
    """
    from femsand.mesh.domain import Domain

    mesh, h0 = grid_mesh(read_esri_ascii(path))
    return Domain(mesh, open=open, wall=wall), h0
