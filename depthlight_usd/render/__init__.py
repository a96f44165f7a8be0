"""The Mitsuba 3 render delegate: the composed shot stage -> AOVs.

``scene`` reads the stage into plain data, ``lights`` splits the emitter for
light sampling, ``mitsuba_scene`` builds Mitsuba scenes, ``passes`` renders
them, ``variant`` picks a Mitsuba variant safely, ``stage`` is the pipeline
stage ``render``.
"""
