"""Model inputs: sources of granular material and the nodal / per-triangle fields
(supports, angles of repose) given as numbers, arrays or functions."""

__all__: list[str] = []
