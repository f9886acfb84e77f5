"""Pictures: pyvista surfaces, matplotlib profiles and histories, animations."""
