"""Run by Blender's Python (``bpy``), not by pytest: import a layer holding
DepthLight's lights at infinity (a ``UsdLux.DomeLight``, a
``UsdLux.DistantLight`` sun) with ``bpy.ops.wm.usd_import`` and report what
Blender made of them, in Cycles renders.

``python bpy_lights_script.py -- JSON`` with JSON keys ``usd``, ``out_json``,
``workdir`` (for the renders' EXRs), ``world`` (make a World before the
import: Blender 5.0.1 puts a DomeLight only into an existing one), ``views``
(USD Y-up directions: the World's radiance seen along each, through a
5-degree camera, nothing else in the scene) and, for the sun, ``intensity``,
``exposure``, ``angle_deg``: a white Lambertian floor (Diffuse BSDF, colour
1, roughness 0), the World removed, lit by the first Sun lamp alone with its
Strength and Angle as imported (``as_imported``) and as docs/usd.md says to
set them (``as_documented``: Strength = ``inputs:intensity x
2^inputs:exposure``, Angle = ``inputs:angle``), seen from straight above.

The JSON: ``world`` (whether the scene has one, its Environment Texture's
colour space), ``views`` (mean linear RGB per view, Blender's working space),
``lights`` (per Sun lamp: strength, colour, angle in degrees, the direction
toward it in the USD frame: the importer turns Y-up into Blender's Z-up,
``(x, y, z)_usd = (x, z, -y)_blender``), ``working_space``, ``as_imported``,
``as_documented`` (the floor's mean linear RGB).
"""

import json
import math
import sys

import bpy
from mathutils import Vector


def to_blender(v):
    return Vector((v[0], -v[2], v[1]))


def render_mean(path):
    """Render the scene's camera to ``path`` (linear EXR) and return its mean RGB."""
    bpy.context.scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    pixels = list(bpy.data.images.load(path).pixels)
    n = len(pixels) // 4
    return [sum(pixels[c::4]) / n for c in range(3)]


def setup_render(scene):
    render = scene.render
    render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples = "CPU", 64
    scene.cycles.use_denoising = scene.cycles.use_adaptive_sampling = False
    scene.cycles.max_bounces = 1
    render.resolution_x = render.resolution_y = 8
    render.resolution_percentage = 100
    render.image_settings.file_format, render.image_settings.color_depth = "OPEN_EXR", "32"


def white_floor():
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


def main():
    args = json.loads(sys.argv[sys.argv.index("--") + 1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if args.get("world"):
        scene.world = bpy.data.worlds.new("World")
    bpy.ops.wm.usd_import(filepath=args["usd"])
    facts = {"lights": [], "views": [], "working_space": bpy.data.colorspace.working_space}
    environment = [n for n in scene.world.node_tree.nodes if n.type == "TEX_ENVIRONMENT"] if scene.world else []
    facts["world"] = {"exists": scene.world is not None,
                      "texture_colorspace": environment[0].image.colorspace_settings.name if environment else None}
    suns = [ob for ob in bpy.data.objects if ob.type == "LIGHT" and ob.data.type == "SUN"]
    for ob in suns:
        shine = ob.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0))   # a Blender lamp shines along its -Z
        facts["lights"].append({"name": ob.name, "strength": ob.data.energy, "colour": list(ob.data.color),
                                "angle_deg": math.degrees(ob.data.angle),
                                "toward_usd": [-shine.x, -shine.z, shine.y]})
    setup_render(scene)
    camera_data = bpy.data.cameras.new("view")
    camera = bpy.data.objects.new("view", camera_data)
    scene.collection.objects.link(camera)
    scene.camera = camera
    camera_data.angle = math.radians(5.0)
    for ob in suns:
        ob.hide_render = True   # the views see the World alone
    for i, usd in enumerate(args.get("views", [])):
        camera.rotation_euler = to_blender(usd).to_track_quat("-Z", "Y").to_euler()   # a camera looks down -Z
        facts["views"].append(render_mean(f"{args['workdir']}/view{i}.exr"))
    if suns and "intensity" in args:
        scene.world = None
        white_floor()
        camera_data.type, camera_data.ortho_scale = "ORTHO", 1.0
        camera.rotation_euler = (0.0, 0.0, 0.0)   # looking down -Z onto the floor
        camera.location = (0.0, 0.0, 5.0)
        sun = suns[0]
        sun.hide_render = False
        for ob in suns[1:]:
            ob.hide_render = True
        facts["as_imported"] = render_mean(f"{args['workdir']}/imported.exr")
        sun.data.energy = args["intensity"] * 2.0 ** args["exposure"]
        sun.data.angle = math.radians(args["angle_deg"])
        facts["as_documented"] = render_mean(f"{args['workdir']}/documented.exr")
    with open(args["out_json"], "w") as f:
        json.dump(facts, f, indent=1)


main()
