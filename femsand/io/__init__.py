"""Files: VTU / PVD series and history tables, checkpoints, case files."""

__all__: list[str] = []
