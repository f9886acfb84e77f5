import os
from pathlib import Path

import pytest
from projection_cases import clarabel_refs, disk_open, square_sloped, square_walls  # noqa: F401

os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT / "meshes"


@pytest.fixture(scope="session")
def meshes() -> Path:
    return MESHES


@pytest.fixture(scope="session")
def coarse_disk():
    import femsand as fs

    return fs.Domain.disk(1.0, h=0.1)
