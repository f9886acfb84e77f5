"""Diagnostics, exact solutions, profiles and refinement studies."""
