"""The farm: a plate sequence's frames rendered and composited as tasks
(serially, on Dask distributed, or as an OpenCue job a studio submits),
resumable frame by frame (docs/sequences.md)."""
