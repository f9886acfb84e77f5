"""History tables: equal-length columns written as CSV, atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from femsand.io.files import atomic_write_text

__all__ = ["write_history_csv"]


def write_history_csv(path: str | os.PathLike, columns: dict[str, np.ndarray]) -> None:
    """Write equal-length columns as a CSV file (atomically)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    lines = [",".join(names)] + [",".join(f"{v:.17g}" for v in row) for row in data]
    atomic_write_text(Path(path), "\n".join(lines) + "\n")
