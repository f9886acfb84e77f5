"""The Python blocks of README.md and of the documentation pages run as they stand, in
the order of their page and sharing its names, in a fresh working directory.  A block
that only illustrates (it needs the user's own files or a running cluster) says so in an
``<!-- illustration: why -->`` line above it and is skipped; the skips are listed."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = ["README.md"] + sorted(
    str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts
)
BLOCK = re.compile(r"(<!-- illustration: (?P<why>[^\n]*?) -->\n)?```python\n(?P<code>.*?)```", re.S)


def blocks(page):
    """The ``(code, why)`` of every Python block of a page (``why`` None: it runs)."""
    text = (ROOT / page).read_text(encoding="utf-8")
    return [(m["code"], m["why"]) for m in BLOCK.finditer(text)]


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in PAGES if blocks(p)])
def test_the_python_blocks_of_a_page_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    names = {"__name__": "__doc__"}
    for i, (code, why) in enumerate(blocks(page)):
        if why is None:
            exec(compile(code, f"{page}, block {i + 1}", "exec"), names)


def test_every_skipped_block_says_why():
    skipped = [(p, why) for p in PAGES for _, why in blocks(p) if why is not None]
    assert all(why.strip() for _, why in skipped)
    # the skipped blocks are few: the rest of the documentation runs
    total = sum(len(blocks(p)) for p in PAGES)
    assert len(skipped) <= 2 and total >= 10, (skipped, total)


def test_the_pages_name_no_path_of_the_checkout_in_python():
    """Python blocks reach the bundled meshes through ``fs.bundled_mesh``, which works
    from any folder, not through a path relative to the checkout."""
    for page in PAGES:
        for code, why in blocks(page):
            if why is None:
                assert '"meshes/' not in code, page
