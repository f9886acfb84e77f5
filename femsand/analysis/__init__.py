"""Diagnostics, exact solutions, profiles and refinement studies."""

__all__: list[str] = []
