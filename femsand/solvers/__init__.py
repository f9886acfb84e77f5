"""Solvers of the projection step (interior point, Clarabel, augmented Lagrangian,
ALG2), the Newton matrix and its factorisations, and SPD linear solves."""

__all__: list[str] = []
