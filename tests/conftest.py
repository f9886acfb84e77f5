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


#: a small sweepable case: the bundled walled bin under a disc source, four steps
BIN_CASE = """
[mesh]
file = "{mesh}"
open = "open"
wall = "wall"
[model]
k = 0.8
[[sources]]
type = "disk"
center = [0.6, 0.4]
radius = 0.1
rate = 1.0
[time]
t_end = 1.0
dt = 0.25
[output]
name = "bin"
"""


@pytest.fixture
def case(tmp_path):
    """The bin case written to ``tmp_path / "bin.toml"``."""
    from femsand.io.bundled import bundled_mesh

    p = tmp_path / "bin.toml"
    p.write_text(BIN_CASE.format(mesh=bundled_mesh("bin").as_posix()))
    return p
