"""Domains and meshes: boundary parts (open Gamma1, walls Gamma2), built-in shapes
meshed with gmsh, and the P1 building blocks (gradients, areas, mass matrices)."""

__all__: list[str] = []
