"""Ground-truth evaluation of composites and lighting (``depthlight eval``):
the metric functions live in :mod:`depthlight_usd.eval.metrics`."""
