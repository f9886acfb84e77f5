"""A Sphinx extension that builds femsand's gallery from ``examples/``.

While the documentation is built, every example named in ``femsand_gallery_examples``
runs at small size (``main(out=..., small=True)``, the size the tests use) and one page
per example is generated in ``gallery/``: the example's docstring, the pictures it
wrote and its source.  ``gallery/index.md`` shows them side by side.  A failing
example fails the build.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import time
from pathlib import Path

from sphinx.util import logging

log = logging.getLogger(__name__)


#: the end of a sentence: a full stop before a capital, not that of "Fig." or "e.g."
_SENTENCE_END = re.compile(r"(?<!\bFig)(?<!\be\.g)(?<!\bi\.e)\.\s+(?=[A-Z(])")


def _title_and_text(doc: str) -> tuple[str, str]:
    """The docstring's first sentence (one line) and the rest."""
    first, _, rest = (doc or "").strip().partition("\n\n")
    first = " ".join(first.split())
    end = _SENTENCE_END.search(first)
    sentence, more = (first, "") if end is None else (first[: end.start()], first[end.end() :])
    return sentence.rstrip("."), (more + "\n\n" + rest).strip()


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"femsand_example_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _rst_text(text: str) -> str:
    """The example docstrings use ``literal`` and plain text: valid MyST as it is,
    except the reST double back-quotes, which MyST reads as single."""
    text = text.replace("``", "`")
    # a command line is code: copied as it is (no dash turned into an en dash)
    return re.sub(r"(?m)^Run:\s+(.+)$", r"Run: `\1`", text)


def build_gallery(app) -> None:
    docs = Path(app.srcdir)
    examples = docs.parent / "examples"
    out = docs / "gallery" / "generated"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    cards = []
    for name in app.config.femsand_gallery_examples:
        src = examples / f"{name}.py"
        module = _load(src)
        title, text = _title_and_text(module.__doc__)
        run = out / name
        tic = time.perf_counter()
        module.main(out=str(run), small=True)
        seconds = time.perf_counter() - tic
        pngs = sorted(run.glob("*.png"))
        if not pngs:
            raise RuntimeError(f"example {name} wrote no picture")
        for p in pngs:
            shutil.copy(p, out / f"{name}-{p.name}")
        shutil.rmtree(run)
        log.info(f"[gallery] {name}: {len(pngs)} pictures in {seconds:.1f} s")
        pictures = "\n\n".join(
            f"```{{image}} {name}-{p.name}\n:alt: {p.stem}\n:width: 100%\n```" for p in pngs
        )
        (out / f"{name}.md").write_text(
            f"# {title}\n\n{_rst_text(text)}\n\n"
            f"Pictures of the run at the small size the tests use "
            f"(`main(small=True)`, {seconds:.1f} s while these pages were built):\n\n"
            f"{pictures}\n\n## Source\n\n"
            f"```{{literalinclude}} ../../../examples/{name}.py\n:language: python\n```\n"
        )
        cards.append((name, title, f"{name}-{pngs[0].name}"))
    rows = "\n".join(
        f"* - ```{{image}} generated/{png}\n    :target: generated/{name}.html\n"
        f"    :width: 260px\n    ```\n  - [{title}](generated/{name}.md)"
        for name, title, png in cards
    )
    toctree = "\n".join(f"generated/{name}" for name, _, _ in cards)
    (docs / "gallery" / "index.md").write_text(
        "# Gallery\n\n"
        "Every example is a short script in `examples/` that writes a VTK series (open the "
        "`.pvd` in ParaView) and PNG pictures; run one with `python examples/NAME.py`.  "
        "The pictures below come from the examples run at small size while this "
        "documentation was built.\n\n"
        f"```{{list-table}}\n:widths: 30 70\n\n{rows}\n```\n\n"
        f"```{{toctree}}\n:hidden:\n\n{toctree}\n```\n"
    )


def setup(app):
    app.add_config_value("femsand_gallery_examples", [], "env")
    app.connect("builder-inited", build_gallery)
    return {"version": "1", "parallel_read_safe": True}
