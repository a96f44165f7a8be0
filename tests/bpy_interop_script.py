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
catchers are then given what the delegate renders them as where objects are
lit (docs/render.md, "The catcher is the real surface"): the real surface,
black, emitting the emitter's texture in the direction the camera sees each
point (the mesh split into a 16 x 16 grid, each corner's uv the panorama's,
u unwrapped across the seam; the delegate also leaves out parts the camera
does not see past the room's mesh, which the sample's table top does not
have); the shot's USD authors them as Lambertian cards of their albedo, for
the shadow passes. The
film is transparent (no world: the shot has none), so ``objects`` is
premultiplied. Cycles' pixel filter is a 1-pixel box like Mitsuba's, with
no denoising, adaptive sampling, clamping or glossy blur, so both estimate
the same integral. The EXR is in the working space (``working_space`` in
the JSON; Linear Rec.709 by default).

The JSON written: the camera (lens and sensor width in mm, horizontal angle,
position and forward direction converted back to the USD frame: the
importer turns Y-up into Blender's Z-up, ``(x, y, z)_usd = (x, z, -y)_blender``),
and the emitter's material wiring (what feeds Principled's Emission Color,
the texture's colour space and UV map).
"""

import json
import math
import sys

import bpy
from mathutils import Vector

#: edge cuts of a catcher's faces: a 16 x 16 grid per quad, as the delegate splits them
CATCHER_CUTS = 15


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


def emitter_wiring(ob) -> dict:
    """What the emitter's material connects: Principled Emission Color <- Image Texture <- UV Map."""
    facts = {"material": None, "emission_from": None, "image": None, "colorspace": None, "uv_from": None,
             "uv_map": None, "mesh_uv_layers": [layer.name for layer in ob.data.uv_layers]}
    material = ob.material_slots[0].material if ob.material_slots else None
    if material is None or material.node_tree is None:
        return facts
    facts["material"] = material.name
    principled = next((n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    texture = upstream(principled.inputs["Emission Color"]) if principled else None
    facts["emission_from"] = texture.type if texture else None
    if texture is not None and texture.type == "TEX_IMAGE":
        facts["image"] = bpy.path.abspath(texture.image.filepath)
        facts["colorspace"] = texture.image.colorspace_settings.name
        uv = upstream(texture.inputs["Vector"])
        facts["uv_from"] = uv.type if uv else None
        facts["uv_map"] = uv.uv_map if uv is not None and uv.type == "UVMAP" else None
    return facts


def panorama_uv(point_usd, centre_usd):
    """Blender uv (v up) of the panorama texel seen from ``centre_usd`` towards
    ``point_usd`` (docs/conventions.md: ``u = (1 - atan2(x, z) / pi) / 2``,
    ``v = 0.5 - asin(y) / pi`` from the top)."""
    d = point_usd - centre_usd
    lon = math.atan2(d.x, d.z)
    lat = math.asin(max(-1.0, min(1.0, d.y / d.length)))
    return (0.5 * (1.0 - lon / math.pi)) % 1.0, 0.5 + lat / math.pi


def make_catcher_surface(ob, image, centre_usd):
    """The catcher ``ob`` as the delegate renders it where objects are lit."""
    import bmesh  # only once bpy is imported: the bpy module provides it

    bm = bmesh.new()
    bm.from_mesh(ob.data)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=CATCHER_CUTS, use_grid_fill=True)
    layer = bm.loops.layers.uv.new("panorama")
    for face in bm.faces:
        uvs = [panorama_uv(Vector(to_usd(ob.matrix_world @ loop.vert.co)), centre_usd) for loop in face.loops]
        if max(u for u, _ in uvs) - min(u for u, _ in uvs) > 0.5:  # across u = 0/1
            uvs = [(u + 1.0 if u < 0.5 else u, v) for u, v in uvs]
        for loop, uv in zip(face.loops, uvs):
            loop[layer].uv = uv
    bm.to_mesh(ob.data)
    bm.free()
    material = bpy.data.materials.new(f"{ob.name}Surface")
    tree = material.node_tree
    tree.nodes.clear()
    uv_map = tree.nodes.new("ShaderNodeUVMap")
    uv_map.uv_map = "panorama"
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    texture.extension = "REPEAT"
    emission = tree.nodes.new("ShaderNodeEmission")
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    tree.links.new(uv_map.outputs["UV"], texture.inputs["Vector"])
    tree.links.new(texture.outputs["Color"], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    ob.data.materials.clear()
    ob.data.materials.append(material)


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
    catchers = []
    for ob in scene.objects:
        if ob.type != "MESH":
            continue
        if "Objects" in list(ancestors(ob)):
            facts["objects"].append(ob.name)
        else:
            ob.is_holdout = True
            facts["holdouts"].append(ob.name)
            if ob.name == "Emitter":
                facts["emitter"] = emitter_wiring(ob)
                emitter = ob
            else:
                catchers.append(ob)
    texture = next(n for n in emitter.material_slots[0].material.node_tree.nodes if n.type == "TEX_IMAGE")
    for ob in catchers:
        make_catcher_surface(ob, texture.image, Vector(facts["camera"]["position_m"]))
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
