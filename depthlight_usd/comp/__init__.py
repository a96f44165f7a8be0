"""Compositing the render passes into the plate (``composite``), the Nuke
script that does the same (``nuke``) and the pipeline stage ``comp``."""
