"""Every example runs at small size and writes VTK and pictures that are not blank."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from femsand.io.vtk import read_pvd

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NAMES = ["cone_on_disk", "roof_table", "bin_walls", "lshape_table", "windrow", "avalanche",
         "outflow_parts"]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _not_blank(png):
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    return img.shape[0] > 200 and img.std() > 5 and len(np.unique(img.reshape(-1, 3), axis=0)) > 20


@pytest.mark.parametrize("name", NAMES)
def test_example_writes_vtk_and_pictures(name, tmp_path):
    res = _load(name).main(out=str(tmp_path), small=True)
    pvds = list(tmp_path.glob("*.pvd"))
    assert len(pvds) == 1 and len(read_pvd(pvds[0])) == len(res.times)
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(_not_blank(p) for p in pngs), pngs
    assert res.balance_error.max() < 1e-8


def test_every_example_is_tested():
    # bcre_fig3 writes two series (one per nu) and is run by tests/test_bcre.py
    assert sorted(NAMES + ["bcre_fig3"]) == sorted(p.stem for p in EXAMPLES.glob("*.py"))
