"""Run by Blender's Python (``bpy``), not by pytest: import a DepthLight shot
the way a Blender user does (``bpy.ops.wm.usd_import``), report what came
through, and render the objects pass in Cycles.

``python bpy_interop_script.py -- JSON`` with JSON keys: ``usd`` (shot.usda),
``out_exr``, ``out_json``, ``resolution`` ``[w, h]``, ``window`` ``[x0, y0,
x1, y1]`` (pixels, y down; rendered as a border, the rest 0), ``spp``,
``bounces`` (Cycles' max bounces: Mitsuba's path depth minus 2), ``threads``.

The objects pass: every mesh not under ``/World/Objects`` (the emitter and
the catchers: real geometry) is a Cycles *holdout*: it lights, shadows and
reflects into the objects but gives 0 colour and alpha to camera rays, which
is what the Mitsuba delegate's ``objects`` AOV means (docs/render.md). The
catchers are imported as the shot authors them, nothing rebuilt: their
default ``catcherLook`` is ``plate``, black and emitting the emitter's
texture through their own ``st`` (docs/usd.md), what the delegate renders
them as where objects are lit. The film is transparent (no world: the shot
has none), so ``objects`` is premultiplied. Cycles' pixel filter is a
1-pixel box like Mitsuba's, with no denoising, adaptive sampling, clamping
or glossy blur, so both estimate the same integral. The EXR is in the
working space (``working_space`` in the JSON; Linear Rec.709 by default).

The JSON written: the camera (lens and sensor width in mm, horizontal angle,
position and forward direction converted back to the USD frame: the
importer turns Y-up into Blender's Z-up, ``(x, y, z)_usd = (x, z, -y)_blender``),
and the emitter's and each catcher's material wiring (what feeds
Principled's Emission Color and Base Color, the texture's colour space and
UV map).
"""

import json
import sys

import bpy
from mathutils import Vector


def to_usd(v):
    """A Blender Z-up vector in the USD Y-up frame the shot was written in."""
    return [v.x, v.z, -v.y]


def upstream(socket):
    """The node linked into an input socket, or None."""
    return socket.links[0].from_node if socket.is_linked else None


def ancestors(ob):
    while ob is not None:
        yield ob.name
        ob = ob.parent


def emission_wiring(ob) -> dict:
    """What an emitting material connects: Principled Emission Color <- Image Texture <- UV Map;
    and its Base Color and Emission Strength."""
    facts = {"material": None, "emission_from": None, "image": None, "colorspace": None, "uv_from": None,
             "uv_map": None, "mesh_uv_layers": [layer.name for layer in ob.data.uv_layers], "base_color": None,
             "emission_strength": None}
    material = ob.material_slots[0].material if ob.material_slots else None
    if material is None or material.node_tree is None:
        return facts
    facts["material"] = material.name
    principled = next((n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    texture = upstream(principled.inputs["Emission Color"]) if principled else None
    facts["emission_from"] = texture.type if texture else None
    if principled is not None:
        facts["base_color"] = list(principled.inputs["Base Color"].default_value)[:3]
        facts["emission_strength"] = principled.inputs["Emission Strength"].default_value
    if texture is not None and texture.type == "TEX_IMAGE":
        facts["image"] = bpy.path.abspath(texture.image.filepath)
        facts["colorspace"] = texture.image.colorspace_settings.name
        uv = upstream(texture.inputs["Vector"])
        facts["uv_from"] = uv.type if uv else None
        facts["uv_map"] = uv.uv_map if uv is not None and uv.type == "UVMAP" else None
    return facts


def main():
    args = json.loads(sys.argv[sys.argv.index("--") + 1])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=args["usd"])
    scene = bpy.context.scene
    cameras = [o for o in scene.objects if o.type == "CAMERA"]
    facts = {"cameras": len(cameras), "objects": [], "holdouts": []}
    if cameras:
        cam = cameras[0]
        scene.camera = cam
        rotation = cam.matrix_world.to_3x3()
        facts["camera"] = {"lens_mm": cam.data.lens, "sensor_width_mm": cam.data.sensor_width,
                           "sensor_fit": cam.data.sensor_fit, "angle_x_rad": cam.data.angle_x,
                           "position_m": to_usd(cam.matrix_world.translation),
                           "forward": to_usd(rotation @ Vector((0.0, 0.0, -1.0))),
                           "up": to_usd(rotation @ Vector((0.0, 1.0, 0.0)))}
    facts["catchers"] = {}
    for ob in scene.objects:
        if ob.type != "MESH":
            continue
        if "Objects" in list(ancestors(ob)):
            facts["objects"].append(ob.name)
        else:
            ob.is_holdout = True
            facts["holdouts"].append(ob.name)
            if ob.name == "Emitter":
                facts["emitter"] = emission_wiring(ob)
            else:
                facts["catchers"][ob.name] = emission_wiring(ob)
    render = scene.render
    render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = int(args["spp"])
    cycles.use_adaptive_sampling = False
    cycles.use_denoising = False
    for name in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces",
                 "transparent_max_bounces"):
        setattr(cycles, name, int(args["bounces"]))
    cycles.blur_glossy = 0.0
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0
    cycles.pixel_filter_type = "BOX"
    cycles.filter_width = 1.0
    cycles.seed = 1
    render.film_transparent = True
    render.resolution_x, render.resolution_y = args["resolution"]
    render.resolution_percentage = 100
    render.threads_mode = "FIXED"
    render.threads = int(args.get("threads", 2))
    width, height = args["resolution"]
    x0, y0, x1, y1 = args["window"]
    render.use_border, render.use_crop_to_border = True, False
    render.border_min_x, render.border_max_x = x0 / width, x1 / width
    render.border_min_y, render.border_max_y = 1.0 - y1 / height, 1.0 - y0 / height  # Blender's y is up
    render.image_settings.file_format = "OPEN_EXR"
    render.image_settings.color_depth = "32"
    render.filepath = args["out_exr"]
    facts["working_space"] = bpy.data.colorspace.working_space  # what the EXR's values are in
    bpy.ops.render.render(write_still=True)
    with open(args["out_json"], "w") as f:
        json.dump(facts, f, indent=1)


main()
