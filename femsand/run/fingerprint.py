"""Fingerprints of what a checkpoint belongs to: the mesh, the model and its inputs.

A checkpoint stores one short digest per item; resuming compares them with the model
at hand and names every item that differs, so that a run is never continued on
another mesh, support, ``k`` field, boundary split, source or set of parameters.
"""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["fingerprint", "mismatches"]

PREFIX = "fingerprint:"


def digest(value) -> str:
    """A 16-hex-digit SHA-256 digest of an array (dtype, shape and bytes) or of the
    ``repr`` of anything else."""
    h = hashlib.sha256()
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    else:
        h.update(repr(value).encode())
    return h.hexdigest()[:16]


def fingerprint(model) -> dict[str, str]:
    """Digests of the model's mesh, support, initial boundary split, ``k`` and source,
    and of the parameters its ``parameters()`` method names (checkpoint keys
    ``fingerprint:<item>``)."""
    cfg = model.initial_configuration
    mesh = model.space.mesh
    items = {
        "mesh": np.concatenate((np.ravel(mesh.p), np.ravel(mesh.t).astype(float))),
        "support": np.asarray(model.h0, dtype=float),
        "open boundary": np.asarray(cfg.domain.open_nodes),
        "k": np.asarray(cfg.k, dtype=float) if cfg.k is not None else None,
        "source": cfg.source,
    }
    parameters = getattr(model, "parameters", None)
    if parameters is not None:
        items.update(parameters())
    return {PREFIX + name: digest(v) for name, v in items.items()}


def mismatches(stored: dict, current: dict[str, str]) -> list[str]:
    """Names of the items whose digests in the checkpoint ``stored`` (its arrays by
    key) differ from ``current``; an item the checkpoint lacks counts as differing."""
    return [
        key[len(PREFIX) :]
        for key, value in current.items()
        if key not in stored or str(stored[key]) != value
    ]
