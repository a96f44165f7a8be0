"""Learned and external backends of the estimation stages.

``runtime``: ONNX Runtime sessions (created once per model file, reused) and
their input/output checks. ``depth``, ``hdr`` and ``inpaint``: the model
contracts (Depth Anything V2, LANet-style LDR -> HDR, LaMa-style inpainting)
with their pre- and post-processing; ``command``: a studio's own outpainter
run as a command. The stage modules register these as methods; see
``docs/models.md``.
"""
