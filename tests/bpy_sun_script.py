"""Run by Blender's Python (``bpy``), not by pytest: import a layer holding a
DepthLight sun (``UsdLux.DistantLight``) with ``bpy.ops.wm.usd_import``,
report the Sun lamp Blender made of it, then render in Cycles a white
Lambertian floor (Diffuse BSDF, colour 1) lit by that lamp alone, with the
lamp's Strength and Angle as imported (``as_imported``) and as the docs say
to set them (``as_documented``: Strength = ``inputs:intensity x
2^inputs:exposure``, Angle = ``inputs:angle``).

``python bpy_sun_script.py -- JSON`` with JSON keys ``usd``, ``out_json``,
``workdir`` (for the renders' EXRs), ``intensity``, ``exposure``, ``angle_deg``.

The JSON: ``lights`` (per Sun lamp: strength, colour, angle in degrees, the
direction toward the light in the USD Y-up frame, ``(x, y, z)_usd = (x, z,
-y)_blender``), ``working_space`` and, per render, the floor's mean linear
radiance (Blender's working space) over the 8 x 8 pixels of an orthographic
camera looking straight down at it.
"""

import json
import math
import sys

import bpy
from mathutils import Vector


def floor_radiance(sun, strength, angle_rad, path):
    """Mean RGB of the floor seen from above with only ``sun`` lighting it."""
    sun.data.energy, sun.data.angle = strength, angle_rad
    scene = bpy.context.scene
    render = scene.render
    render.filepath = path
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(path)
    pixels = list(image.pixels)
    n = len(pixels) // 4
    return [sum(pixels[c::4]) / n for c in range(3)]


def main():
    args = json.loads(sys.argv[sys.argv.index("--") + 1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=args["usd"])
    facts = {"lights": []}
    suns = [ob for ob in bpy.data.objects if ob.type == "LIGHT" and ob.data.type == "SUN"]
    for ob in suns:
        shine = ob.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0))   # a Blender lamp shines along its -Z
        facts["lights"].append({"name": ob.name, "strength": ob.data.energy, "colour": list(ob.data.color),
                                "angle_deg": math.degrees(ob.data.angle),
                                "toward_usd": [-shine.x, -shine.z, shine.y]})
    scene = bpy.context.scene
    scene.world = None
    bpy.ops.mesh.primitive_plane_add(size=40.0, location=(0.0, 0.0, 0.0))
    floor = bpy.context.active_object
    material = bpy.data.materials.new("white")
    material.use_nodes = True
    nodes = material.node_tree.nodes
    nodes.clear()
    diffuse = nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    diffuse.inputs["Roughness"].default_value = 0.0   # Lambertian
    output = nodes.new("ShaderNodeOutputMaterial")
    material.node_tree.links.new(diffuse.outputs["BSDF"], output.inputs["Surface"])
    floor.data.materials.append(material)
    camera_data = bpy.data.cameras.new("top")
    camera_data.type, camera_data.ortho_scale = "ORTHO", 1.0
    camera = bpy.data.objects.new("top", camera_data)
    camera.location = (0.0, 0.0, 5.0)   # looking down -Z onto the floor
    scene.collection.objects.link(camera)
    scene.camera = camera
    render = scene.render
    render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples = "CPU", 64
    scene.cycles.use_denoising = scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 1
    render.resolution_x = render.resolution_y = 8
    render.resolution_percentage = 100
    render.image_settings.file_format, render.image_settings.color_depth = "OPEN_EXR", "32"
    scene.view_settings.view_transform = "Standard"
    facts["working_space"] = bpy.data.colorspace.working_space
    if suns:
        sun = suns[0]
        imported = (sun.data.energy, sun.data.angle)
        facts["as_imported"] = floor_radiance(sun, *imported, f"{args['workdir']}/imported.exr")
        documented = args["intensity"] * 2.0 ** args["exposure"], math.radians(args["angle_deg"])
        facts["as_documented"] = floor_radiance(sun, *documented, f"{args['workdir']}/documented.exr")
    with open(args["out_json"], "w") as f:
        json.dump(facts, f, indent=1)


main()
