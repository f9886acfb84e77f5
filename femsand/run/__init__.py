"""The run engine shared by every model: step schedule, events, checkpoints and
trackers (VTK series, history, progress, callbacks)."""

__all__: list[str] = []
