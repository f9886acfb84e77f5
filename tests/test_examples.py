import importlib.util
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cone_example_writes_vtk_and_a_picture(tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    res = _load("cone_on_disk").main(out=str(tmp_path), h=0.15, steps=3)
    assert (tmp_path / "cone.pvd").is_file()
    png = np.asarray(Image.open(tmp_path / "cone.png").convert("L"), dtype=float)
    assert png.shape[0] > 300 and png.std() > 10          # not blank
    assert res.balance_error.max() < 1e-8
