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
from depthlight_usd.errors import ShotStateError
from depthlight_usd.framework.stage import StageSpec
from depthlight_usd.usd.authoring import set_frame_range
from depthlight_usd.usd.layers import composition_problem


def author_render_settings(stage, resolution, preset, product_path: str = layout.AOVS):
    from pxr import Gf, Sdf, UsdGeom, UsdRender

    for scope in ("/Render", "/Render/Products", "/Render/Vars"):
        UsdGeom.Scope.Define(stage, scope)  # typed: an untyped `def` is an error to validators
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateCameraRel().SetTargets([Sdf.Path("/World/Camera")])
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreatePixelAspectRatioAttr(1.0)
    settings.GetPrim().CreateAttribute("depthlight:quality", Sdf.ValueTypeNames.Token, custom=True).Set(preset.name)
    settings.GetPrim().CreateAttribute("depthlight:spp", Sdf.ValueTypeNames.Int, custom=True).Set(preset.spp)
    settings.GetPrim().CreateAttribute("depthlight:maxDepth", Sdf.ValueTypeNames.Int, custom=True).Set(preset.max_depth)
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
    preset = ctx.preset
    width, height = image_io.image_size(ctx.path(ctx.params.plate_relpath))
    resolution = (preset.render_width_px, max(1, round(preset.render_width_px * height / width)))
    render = ctx.new_layer(layout.RENDER_LAYER)
    author_render_settings(render, resolution, preset)
    render.GetRootLayer().Save()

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
    layer.Save()
    return [f"render settings {resolution[0]}x{resolution[1]}, {preset.spp} spp ({preset.name})"]


SPEC = StageSpec(
    name="shot",
    version=2,
    outputs=(layout.SHOT, layout.RENDER_LAYER),
    inputs=_inputs,
    parameters=_parameters,
    compute=_compute,
    description="shot.usda composing every layer, and the render settings layer",
)
