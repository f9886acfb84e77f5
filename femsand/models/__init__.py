"""The models: the variational model of pile growth and the modified BCRE model.

Each supplies its state, one step, its output fields and its record to the run
engine (:mod:`femsand.run`)."""

__all__: list[str] = []
