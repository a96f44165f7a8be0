"""The shot's contract in one place: every shot-relative path, the stage order
and the AOV names.

A shot folder (docs/usd.md)::

    shot.usda                 sublayers, strongest first (SUBLAYERS)
    layers/*.usda             one per stage that authors USD
    layers/*.usdc             the heavy mesh arrays in crate, sublayered by their .usda
    textures/*.exr            panoramas (ACEScg) and depth (metres)
    source/, plate/           the input and the plate
    preview/contact.png       the estimates at a glance
    render/aovs.exr           the Mitsuba delegate's passes (AOV_CHANNELS)
    comp/                     the composite (EXR, PNG, Nuke script, plate)
    shot.usdz                 the packaged shot (``depthlight package``)

Stage modules, the render delegate and the compositor take their paths from
here, never from each other, so none of them imports another.
"""

from __future__ import annotations

from pathlib import Path

SHOT = "shot.usda"

CAMERA_LAYER = "layers/camera.usda"
EMITTER_LAYER = "layers/emitter.usda"
#: the emitter mesh's arrays in crate (binary), sublayered by EMITTER_LAYER
EMITTER_GEOMETRY = "layers/emitter_geometry.usdc"
CATCHER_LAYER = "layers/catcher.usda"
#: the catchers' arrays (points, face lists, normals, st) in crate, sublayered by CATCHER_LAYER
CATCHER_GEOMETRY = "layers/catcher_geometry.usdc"
OBJECTS_LAYER = "layers/objects.usda"
RENDER_LAYER = "layers/render.usda"
#: shot.usda's sublayers, strongest first
SUBLAYERS = (RENDER_LAYER, OBJECTS_LAYER, CATCHER_LAYER, EMITTER_LAYER, CAMERA_LAYER)

PANO_LDR = "textures/pano_ldr.exr"
PANO_MASK = "textures/pano_mask.exr"
#: the hdr stage's estimate, before the light fit (the light stage's input)
PANO_HDR_ESTIMATE = "textures/pano_hdr_estimate.exr"
#: the emission texture: the light stage's refined HDR panorama (ACEScg)
PANO_HDR = "textures/pano_hdr.exr"
#: the emitter's emission texture (mesh and dome): PANO_HDR, with the sun taken out when a distant light holds it
PANO_EMISSION = "textures/pano_emission.exr"
DEPTH = "textures/depth.exr"
ASSETS = "assets"
#: the packaged shot (``depthlight package``): every layer and texture in one zip
USDZ = "shot.usdz"
CONTACT_SHEET = "preview/contact.png"
LIGHT_PANEL = "preview/light_fit.png"

AOVS = "render/aovs.exr"
OBJECTS_PREVIEW = "render/objects.png"
SHADOW_PREVIEW = "render/shadow.png"

#: a plate sequence's per-frame outputs (``####`` = the frame number, 4 digits or more: :func:`frame_relpath`)
AOVS_FRAMES = "render/aovs.####.exr"
COMP_FRAMES = "comp/comp.####.exr"
COMP_PLATE_FRAMES = "comp/plate.####.exr"
#: the Nuke script that reads the sequences over the frame range
NUKE_SEQUENCE = "comp/comp_sequence.nk"

COMP = "comp/comp.exr"
COMP_PNG = "comp/comp.png"
NUKE = "comp/comp.nk"
COMP_PLATE = "comp/plate.exr"

#: prim paths of the layers (docs/usd.md)
WORLD = "/World"
CAMERA_PATH = "/World/Camera"
OBJECTS_PATH = "/World/Objects"
DEPTHLIGHT_PATH = "/World/DepthLight"
EMITTER_PATH = "/World/DepthLight/Emitter"
LOOKS_PATH = "/World/DepthLight/Looks"
#: the emitter's material: emits pano_emission.exr through the bound mesh's primvars:st (the catchers' plate look too)
EMITTER_MATERIAL_PATH = f"{LOOKS_PATH}/EmitterMaterial"
#: the far field at infinity (UsdLux.DomeLight) and the sun (UsdLux.DistantLight) of the hybrid emitter
FAR_FIELD_PATH = "/World/DepthLight/FarField"
SUN_PATH = "/World/DepthLight/Sun"
CATCHERS_PATH = "/World/DepthLight/ShadowCatchers"
RENDER_SCOPE = "/Render"
RENDER_SETTINGS_PATH = "/Render/Settings"

#: the estimation stages, in the order a shot is built
ORDER = ("camera", "panorama", "hdr", "depth", "light", "emitter", "objects", "catcher", "preview", "shot")
#: after the shot, on request (``depthlight run --render --comp``, ``depthlight render``, ``depthlight comp``)
RENDER_ORDER = ("render", "comp")
ALL_STAGES = ORDER + RENDER_ORDER

#: AOV layer -> channels, in file order (``layer.channel`` names in render/aovs.exr)
AOV_CHANNELS = {
    "objects": ("R", "G", "B", "A"),
    "shadow": ("R", "G", "B"),
    "catcher": ("R", "G", "B"),
    "mask": ("A",),
    "depth": ("Z",),
}
#: AOV layer -> (USD data type of its RenderVar, what it holds)
AOV_MEANING = {
    "objects": ("color4f", "lighting pass of the objects, premultiplied"),
    "shadow": ("color3f", "catcher with / without objects (1 = unshadowed)"),
    "catcher": ("color3f", "catcher with minus without objects (bounce, colour bleeding)"),
    "mask": ("float", "object coverage after occlusion by real geometry"),
    "depth": ("float", "distance from the camera, metres"),
}


def aov_channel_names() -> list:
    """``layer.channel`` names in file order."""
    return [f"{layer}.{c}" for layer, chans in AOV_CHANNELS.items() for c in chans]


def frame_relpath(template: str, frame: int) -> str:
    """A per-frame output's path: ``####`` of ``template`` replaced by the
    frame number zero-padded to 4 digits (``render/aovs.1001.exr``)."""
    return template.replace("####", f"{int(frame):04d}")


def asset_layers(name: str) -> tuple:
    """A converted (PLY / OBJ) object's text layer and the crate layer of its
    mesh arrays that the text layer sublayers, shot-relative."""
    return f"{ASSETS}/{name}/{name}.usda", f"{ASSETS}/{name}/{name}_geometry.usdc"


def source_relpath(input_path: str) -> str:
    """Where the input file is copied inside the shot."""
    return f"source/{Path(input_path).name}"


def plate_relpath(input_kind: str, input_path: str) -> str:
    """The plate inside the shot: the photo itself, or a perspective view
    rendered from a panorama input (EXR for HDR panoramas)."""
    if input_kind == "photo":
        return source_relpath(input_path)
    return "plate/plate.exr" if input_kind == "pano-hdr" else "plate/plate.png"
