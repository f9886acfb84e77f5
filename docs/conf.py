"""Sphinx configuration of the femsand documentation.

Build:  python -m sphinx -W -b html docs docs/_build/html   (warnings are errors)
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent))
sys.path.insert(0, str(DOCS / "_ext"))
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")

import femsand  # noqa: E402

project = "femsand"
author = "femsand developers"
copyright = "2026, femsand developers"
release = version = femsand.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax served from the site itself: no CDN
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "femsand_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
templates_path = ["_templates"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 3

autosummary_generate = True
autodoc_typehints = "none"  # the numpydoc sections say the types
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "pydata_sphinx_theme"
html_title = f"femsand {release}"
html_theme_options = {"navigation_with_keys": False, "show_toc_level": 2}
html_static_path = ["_static"]
html_css_files = ["femsand.css"]
# pages without sub-pages need no section navigation
SINGLE_PAGES = (
    "index",
    "install",
    "theory",
    "benchmarks",
    "numerics",
    "extending",
    "scaling",
    "changelog",
)
html_sidebars = {page: [] for page in SINGLE_PAGES}


# the gallery: every example, run at small size while the docs are built (the sweep
# example starts a cluster of worker processes and is left to the sweeps guide)
GALLERY_SKIP = {"sweep_bin"}
_examples = sorted(p.stem for p in (DOCS.parent / "examples").glob("*.py"))
femsand_gallery_examples = ["cone_on_disk"] + [
    e for e in _examples if e != "cone_on_disk" and e not in GALLERY_SKIP
]
