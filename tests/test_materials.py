"""UsdPreviewSurface inputs as the delegate reads them back from authored USD, and
what the Mitsuba BSDF then does with them (against the specification's own
statements, not snapshots)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from depthlight_usd.core import colour
from depthlight_usd.render.variant import choose_variant
from depthlight_usd.usd.scene import describe_objects


def _authored(tmp_path, **inputs):
    """A stage with one sphere under /World/Objects bound to a UsdPreviewSurface of ``inputs``
    (name -> (Sdf type name, value, colorSpace or None)); written, reopened, described."""
    path = tmp_path / "m.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Scope.Define(stage, "/World/Objects")
    sphere = UsdGeom.Sphere.Define(stage, "/World/Objects/Ball")
    UsdGeom.Scope.Define(stage, "/World/Objects/Looks")
    material = UsdShade.Material.Define(stage, "/World/Objects/Looks/M")
    shader = UsdShade.Shader.Define(stage, "/World/Objects/Looks/M/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    for name, (type_name, value, space) in inputs.items():
        shader_input = shader.CreateInput(name, getattr(Sdf.ValueTypeNames, type_name))
        shader_input.Set(value)
        if space:
            shader_input.GetAttr().SetColorSpace(space)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    notes = []
    (ball,) = describe_objects(Usd.Stage.Open(str(path)), notes)
    return ball.material, notes


def test_fallbacks_are_the_specifications(tmp_path):
    # UsdPreviewSurface fallbacks: diffuseColor 0.18, roughness 0.5, metallic 0, metallic workflow, ior 1.5
    material, _ = _authored(tmp_path)
    np.testing.assert_allclose(material.base, colour.acescg_to_rec709(np.full(3, 0.18)), atol=1e-6)
    assert (material.roughness, material.metallic, material.specular_f0, material.ior, material.opacity) == (
        0.5, 0.0, None, 1.5, 1.0)


@pytest.mark.parametrize("metallic", [0.0, 0.3, 0.7, 1.0])
def test_metallic_is_read_as_authored_not_rounded(tmp_path, metallic):
    material, _ = _authored(tmp_path, metallic=("Float", metallic, None), roughness=("Float", 0.25, None))
    assert material.metallic == pytest.approx(metallic) and material.roughness == pytest.approx(0.25)
    assert material.specular_f0 is None and not material.is_lambertian


def test_specular_workflow_reads_specular_colour_in_its_colour_space(tmp_path):
    f0 = (0.6, 0.3, 0.1)
    material, _ = _authored(tmp_path, useSpecularWorkflow=("Int", 1, None), metallic=("Float", 1.0, None),
                            specularColor=("Color3f", Gf.Vec3f(*f0), "lin_rec709_scene"))
    np.testing.assert_allclose(material.specular_f0, f0, atol=1e-6)   # float32 colour
    assert not material.is_lambertian
    acescg, _ = _authored(tmp_path, useSpecularWorkflow=("Int", 1, None),
                          specularColor=("Color3f", Gf.Vec3f(*f0), None))  # unauthored space: ACEScg
    np.testing.assert_allclose(acescg.specular_f0, np.clip(colour.acescg_to_rec709(np.array(f0)), 0, 1), atol=1e-6)
    black, _ = _authored(tmp_path, useSpecularWorkflow=("Int", 1, None), specularColor=("Color3f", Gf.Vec3f(0), None))
    assert black.is_lambertian


def test_ior_and_opacity_and_its_threshold(tmp_path):
    material, _ = _authored(tmp_path, ior=("Float", 1.33, None), opacity=("Float", 0.4, None))
    assert material.ior == pytest.approx(1.33) and material.opacity == pytest.approx(0.4)
    cut, _ = _authored(tmp_path, opacity=("Float", 0.4, None), opacityThreshold=("Float", 0.5, None))
    assert cut.opacity == 0.0        # below the threshold: cut out
    kept, _ = _authored(tmp_path, opacity=("Float", 0.6, None), opacityThreshold=("Float", 0.5, None))
    assert kept.opacity == 1.0       # at or above: fully there


def _eval(bsdf_dict, wi, wos):
    """``f(wi, wo) cos(theta_o)`` of a Mitsuba BSDF for one ``wi`` and several ``wo`` (local frame, z = normal)."""
    import drjit as dr
    import mitsuba as mi

    bsdf = mi.load_dict(bsdf_dict)
    n = len(wos)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(*[np.full(n, c) for c in wi])
    si.sh_frame = mi.Frame3f(mi.Normal3f(0, 0, 1))
    wo = mi.Vector3f(wos[:, 0], wos[:, 1], wos[:, 2])
    return np.array(bsdf.eval(mi.BSDFContext(), si, wo)).T


def _directions(k=12, seed=1):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(k, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.1
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_metallic_between_0_and_1_interpolates_the_two_lobes(tmp_path):
    """The specification: 'in between [metallic 0 and 1], we interpolate': f(m) = (1 - m) f(0) + m f(1)."""
    from depthlight_usd.render.mitsuba_scene import bsdf_dict

    choose_variant(log=lambda *_: None)
    wi, wos = np.array([0.3, 0.1, 0.95]) / np.linalg.norm([0.3, 0.1, 0.95]), _directions()
    ends = {}
    for m in (0.0, 1.0, 0.35):
        material, _ = _authored(tmp_path, metallic=("Float", m, None), roughness=("Float", 0.4, None),
                                diffuseColor=("Color3f", Gf.Vec3f(0.8, 0.5, 0.2), "lin_rec709_scene"))
        ends[m] = _eval(bsdf_dict(material), wi, wos)
    np.testing.assert_allclose(ends[0.35], 0.65 * ends[0.0] + 0.35 * ends[1.0], rtol=1e-4, atol=1e-7)
    assert not np.allclose(ends[0.0], ends[1.0], rtol=0.1)   # the two ends do differ


def test_specular_colour_is_the_reflectance_at_normal_incidence(tmp_path):
    """The specification: specularColor is F0, the colour at 0 degrees incidence. A near-mirror
    (roughness 0.05) with a black base then reflects F0 per channel of light arriving along the
    normal: the lobe's directional albedo, estimated by Mitsuba's own BSDF sampling."""
    import drjit as dr
    import mitsuba as mi

    from depthlight_usd.render.mitsuba_scene import bsdf_dict

    choose_variant(log=lambda *_: None)
    f0 = np.array([0.6, 0.3, 0.05])
    material, _ = _authored(tmp_path, useSpecularWorkflow=("Int", 1, None), roughness=("Float", 0.05, None),
                            diffuseColor=("Color3f", Gf.Vec3f(0.0), None),
                            specularColor=("Color3f", Gf.Vec3f(*map(float, f0)), "lin_rec709_scene"))
    bsdf = mi.load_dict(bsdf_dict(material))
    n, rng = 1 << 16, np.random.default_rng(0)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(0.0, 0.0, 1.0)
    si.sh_frame = mi.Frame3f(mi.Normal3f(0, 0, 1))
    _, weight = bsdf.sample(mi.BSDFContext(), si, mi.Float(rng.random(n)), mi.Point2f(rng.random(n), rng.random(n)))
    albedo = np.array(weight).mean(axis=1)
    # 2 %: GGX alpha 0.0025 loses well under 1 % to shadowing at normal incidence; 2^16 samples
    np.testing.assert_allclose(albedo, f0, rtol=0.02)
