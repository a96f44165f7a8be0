"""Stage ``shot``: ``shot.usda``, the layers composed into one stage, and
``layers/render.usda``, the render settings and AOVs as UsdRender prims.

``shot.usda`` sublayers, strongest first: render, objects, catcher,
emitter, camera (all as ``./layers/...``: anchored relative paths, so the
folder can be moved or zipped). It carries ``upAxis = Y``,
``metersPerUnit = 1``, ``defaultPrim = World`` and, in
``customLayerData["depthlight"]``, every parameter of the shot
(``shotParams``) so a stage can be re-run alone.

``layers/render.usda`` declares ``/Render/Settings`` (camera, resolution of
the preset at the plate's aspect, ``depthlight:spp`` / ``depthlight:maxDepth``)
with one product ``render/aovs.exr`` whose RenderVars are the AOVs of
docs/conventions.md (``objects.R/G/B/A``, ``shadow.R/G/B``, ``catcher.R/G/B``,
``mask.A``, ``depth.Z``), so Houdini/Karma users see them.
"""

from __future__ import annotations

from depthlight_usd.core import image_io, layout
from depthlight_usd.core.presets import get_preset
from depthlight_usd.errors import ShotStateError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import set_frame_range
from depthlight_usd.usd.layers import composition_problem


def author_render_settings(stage, resolution, preset, product_path: str = layout.AOVS, *, spp: int | None = None,
                           max_depth: int | None = None):
    from pxr import Gf, Sdf, UsdGeom, UsdRender

    for scope in ("/Render", "/Render/Products", "/Render/Vars"):
        UsdGeom.Scope.Define(stage, scope)  # typed: an untyped `def` is an error to validators
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateCameraRel().SetTargets([Sdf.Path("/World/Camera")])
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreatePixelAspectRatioAttr(1.0)
    settings.GetPrim().CreateAttribute("depthlight:quality", Sdf.ValueTypeNames.Token, custom=True).Set(preset.name)
    settings.GetPrim().CreateAttribute("depthlight:spp", Sdf.ValueTypeNames.Int, custom=True).Set(
        int(spp or preset.spp))
    settings.GetPrim().CreateAttribute("depthlight:maxDepth", Sdf.ValueTypeNames.Int, custom=True).Set(
        int(max_depth or preset.max_depth))
    product = UsdRender.Product.Define(stage, "/Render/Products/AOVs")
    product.CreateProductNameAttr(product_path)
    product.CreateProductTypeAttr("raster")
    product.CreateCameraRel().SetTargets([Sdf.Path("/World/Camera")])
    var_paths = []
    for name, (dtype, doc) in layout.AOV_MEANING.items():
        var = UsdRender.Var.Define(stage, f"/Render/Vars/{name}")
        var.CreateSourceNameAttr(name)
        var.CreateSourceTypeAttr(UsdRender.Tokens.raw)
        var.CreateDataTypeAttr(dtype)
        var.GetPrim().SetDocumentation(doc)
        var_paths.append(var.GetPath())
    product.CreateOrderedVarsRel().SetTargets(var_paths)
    settings.CreateProductsRel().SetTargets([product.GetPath()])
    return settings


def _inputs(params, shot_dir):
    return [layer for layer in layout.SUBLAYERS if layer != layout.RENDER_LAYER]


def _parameters(params, preset):
    return {"shotParams": params.to_json(), "preset": preset.to_dict()}


def _compute(ctx):
    from pxr import UsdGeom

    from depthlight_usd.core.records import layer_record_data

    for rel in _inputs(ctx.params, ctx.shot_dir):  # a layer damaged by hand must not be composed into the shot
        if not ctx.path(rel).exists():
            continue
        problem = composition_problem(ctx.path(rel))
        if problem:
            writer = ctx.writers.get(rel, "that made it")
            raise ShotStateError(f"{ctx.path(rel)} cannot be read ({problem}); nothing was changed: run 'depthlight "
                                 f"stage {writer} {ctx.shot_dir} --force-overwrite' to write it again")
    # what the render will use: the shot's recorded render options over their preset (render.usda tells the
    # truth); the resolution at the preset's width, whose aspect a --width keeps (a 64 px one, rounded, would not)
    options = ctx.params.stage_options("render")
    preset = get_preset(options.get("quality", ctx.params.quality))
    spp, max_depth = int(options.get("spp", preset.spp)), int(options.get("max_depth", preset.max_depth))
    width_px = preset.render_width_px
    width, height = image_io.image_size(ctx.path(ctx.params.plate_relpath))
    resolution = (width_px, max(1, round(width_px * height / width)))
    render = ctx.new_layer(layout.RENDER_LAYER)
    author_render_settings(render, resolution, preset, spp=spp, max_depth=max_depth)
    render.GetRootLayer().Save()

    edited = _read_edited_root(ctx) if layout.SHOT in ctx.edited else None
    shot = ctx.new_layer(layout.SHOT)
    layer = shot.GetRootLayer()
    layer.subLayerPaths = [f"./{p}" for p in layout.SUBLAYERS]
    UsdGeom.SetStageUpAxis(shot, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(shot, 1.0)
    layer.defaultPrim = "World"
    if ctx.params.sequence:  # the composed stage's frame range is the root layer's (docs/sequences.md)
        set_frame_range(shot, ctx.params.sequence)
    data = {"depthlight": {**layer_record_data(ctx.record), "shotParams": ctx.params.to_json()}}
    layer.customLayerData = data
    notes = [] if edited is None else [carry_over_edits(edited, layer)]
    layer.Save()
    return [f"render settings {resolution[0]}x{resolution[1]}, {spp} spp ({preset.name})", *notes]


def _read_edited_root(ctx):
    """The hand-edited ``shot.usda`` as an anonymous layer, before it is written anew."""
    from depthlight_usd.usd.layers import open_shot_layer

    return open_shot_layer(ctx.path(layout.SHOT))


def carry_over_edits(edited, layer) -> str:
    """Carry a hand-edited root layer's opinions into the new ``layer``: its
    prim specs (overs, new prims, changed values: whole, as ``Sdf.CopySpec``
    copies them) and the sublayers it added (kept in front of DepthLight's,
    as strong as they were). The stage metadata DepthLight sets (up axis,
    metres, default prim, frame range) and its records are DepthLight's.
    Returns the note saying what was kept."""
    from pxr import Sdf

    ours = list(layer.subLayerPaths)
    extra = [path for path in edited.subLayerPaths if path not in ours]
    if extra:
        layer.subLayerPaths = [*extra, *ours]
    prims = [spec.name for spec in edited.rootPrims
             if not (spec.name == "World" and spec.typeName == "Xform" and not spec.nameChildren and not spec.properties)]
    for name in prims:  # (an empty /World is the one DepthLight writes: nothing of the user's)
        if layer.GetPrimAtPath(f"/{name}"):
            del layer.rootPrims[name]
        Sdf.CopySpec(edited, f"/{name}", layer, f"/{name}")
    kept = ", ".join(filter(None, [f"prims {', '.join('/' + n for n in prims)}" if prims else "",
                                   f"sublayers {', '.join(extra)}" if extra else ""]))
    if not kept:
        return "shot.usda was edited by hand only in what DepthLight authors there (stage metadata, records): written anew"
    return (f"shot.usda was edited by hand: its opinions kept ({kept}); 'depthlight stage shot SHOT "
            f"--force-overwrite' drops them")



SPEC = StageSpec(
    name="shot",
    version=2,
    outputs=(layout.SHOT, layout.RENDER_LAYER),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    keeps_edits=(layout.SHOT,),
    description="shot.usda composing every layer, and the render settings layer",
)
