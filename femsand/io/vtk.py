"""VTK output: one VTU file per step and a PVD collection that ParaView opens.

Files are written atomically (to a temporary name, then renamed), and the PVD is
rewritten after every step, so a run cut short leaves a consistent, viewable series.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from femsand.io.files import atomic_path, atomic_write_text

__all__ = ["pad3", "write_vtu", "SeriesWriter", "read_pvd"]


def pad3(v: np.ndarray) -> np.ndarray:
    """Pad 2D vectors (n, 2) to 3 components, as ParaView expects."""
    v = np.asarray(v, dtype=float)
    return np.column_stack((v, np.zeros(len(v))))


def write_vtu(
    path: str | os.PathLike, p: np.ndarray, t: np.ndarray, point_data: dict, cell_data: dict
) -> None:
    """Write one triangle mesh with data as a VTU file (atomically).

    Parameters
    ----------
    p : (2, N) node coordinates; t : (3, T) triangles.
    point_data, cell_data : dict of name -> array (N,...) / (T,...).  2D vectors are
        padded to 3 components.
    """
    path = Path(path)
    pts = pad3(p.T)
    pd = {
        k: (pad3(v) if np.ndim(v) == 2 and np.shape(v)[1] == 2 else np.asarray(v))
        for k, v in point_data.items()
    }
    cd = {
        k: [pad3(v) if np.ndim(v) == 2 and np.shape(v)[1] == 2 else np.asarray(v)]
        for k, v in cell_data.items()
    }
    mesh = meshio.Mesh(pts, [("triangle", np.ascontiguousarray(t.T))], point_data=pd, cell_data=cd)
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")


class SeriesWriter:
    """Write a time series ``PREFIX.pvd`` + ``PREFIX/step_NNNNN.vtu``.

    Parameters
    ----------
    prefix : path-like
        ``"out/cone"`` writes ``out/cone.pvd`` and ``out/cone/step_00000.vtu`` ...
    p, t : node coordinates (2, N) and triangles (3, T) of the mesh.
    entries : list of (float, str), optional
        The frames already written (a resumed run).

    Frames ``step_NNNNN.vtu`` in the folder beyond ``entries``, left by an earlier run
    into the same prefix, are removed, so that ParaView's grouping of the files does
    not pick them up.
    """

    def __init__(
        self,
        prefix: str | os.PathLike,
        p: np.ndarray,
        t: np.ndarray,
        entries: list[tuple[float, str]] | None = None,
    ):
        prefix = Path(prefix)
        if prefix.suffix == ".pvd":
            prefix = prefix.with_suffix("")
        self.pvd = prefix.with_suffix(".pvd")
        self.folder = prefix
        self.p, self.t = p, t
        #: (time, relative file) of every step written; a resumed run passes the
        #: entries of its checkpoint and continues the numbering after them
        self.entries: list[tuple[float, str]] = list(entries or [])
        #: how many of them the PVD on disk lists (a failed write leaves it behind)
        self.listed = len(self.entries)
        self.folder.mkdir(parents=True, exist_ok=True)
        for stale in self.folder.glob("step_[0-9][0-9][0-9][0-9][0-9].vtu"):
            if int(stale.stem[5:]) >= len(self.entries):
                stale.unlink()

    def write(self, time: float, point_data: dict, cell_data: dict) -> Path:
        """Write one step and rewrite the collection; returns the VTU path."""
        name = f"step_{len(self.entries):05d}.vtu"
        path = self.folder / name
        write_vtu(path, self.p, self.t, point_data, cell_data)
        self.entries.append((float(time), f"{self.folder.name}/{name}"))
        self._write_pvd()
        return path

    def _write_pvd(self) -> None:
        rows = "\n".join(
            f'    <DataSet timestep="{t:.17g}" group="" part="0" file={quoteattr(f)}/>'
            for t, f in self.entries
        )
        atomic_write_text(
            self.pvd,
            (
                '<?xml version="1.0"?>\n'
                '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                "  <Collection>\n" + rows + "\n  </Collection>\n</VTKFile>\n"
            ),
        )
        self.listed = len(self.entries)


def read_pvd(path: str | os.PathLike) -> list[tuple[float, Path]]:
    """Times and VTU paths listed in a PVD collection."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    root = ET.parse(path).getroot()
    return [
        (float(d.attrib["timestep"]), path.parent / d.attrib["file"]) for d in root.iter("DataSet")
    ]
