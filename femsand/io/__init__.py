"""Files: VTU / PVD series and history tables, checkpoints, case files."""
