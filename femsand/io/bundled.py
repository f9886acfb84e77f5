"""The meshes and elevation grids that ship with femsand, reachable from anywhere."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from femsand.errors import InputError

__all__ = ["bundled_mesh", "BUNDLED"]

#: The bundled files: name -> suffix (``meshes/README.md`` describes each).
BUNDLED = {
    "disk": ".msh",
    "table": ".msh",
    "bin": ".msh",
    "bin_v22": ".msh",
    "lshape": ".msh",
    "plate_hole": ".msh",
    "west_bijou_gully": ".asc",
}


def bundled_mesh(name: str) -> Path:
    """Path of a mesh or elevation grid shipped with femsand.

    Parameters
    ----------
    name : str
        ``"disk"`` (unit disk, all open), ``"table"`` (square, all open), ``"bin"``
        (rectangle open at the top, walls elsewhere; ``"bin_v22"`` the same in MSH 2.2),
        ``"lshape"``, ``"plate_hole"`` (a walled box with a drain hole), or
        ``"west_bijou_gully"`` (a LiDAR DEM as an ESRI ASCII grid, for
        :func:`femsand.grid_domain`).

    Raises
    ------
    InputError
        If ``name`` is not a bundled file.

    Examples
    --------
    >>> import femsand as fs
    >>> fs.Domain.from_file(fs.bundled_mesh("bin")).ntriangles
    1872
    """
    if name not in BUNDLED:
        raise InputError(f"no bundled mesh named {name!r}; there are {', '.join(BUNDLED)}")
    folders = [Path(__file__).resolve().parents[2] / "meshes"]  # a source checkout
    spec = importlib.util.find_spec("femsand.meshes")  # an installed package
    if spec is not None:
        folders = [Path(p) for p in (spec.submodule_search_locations or [])] + folders
    for folder in folders:
        path = folder / f"{name}{BUNDLED[name]}"
        if path.is_file():
            return path
    raise InputError(
        f"the bundled file {name}{BUNDLED[name]} is missing (looked in "
        f"{', '.join(map(str, folders))}): reinstall femsand"
    )
