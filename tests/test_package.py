"""depthlight package: the shot as one .usdz with every layer and texture inside."""

import threading
import time
import zipfile

from pxr import Usd, UsdGeom, UsdShade, UsdUtils

from depthlight_usd.console.main import main


def test_package_holds_every_layer_and_texture_and_opens(shot_copy, capsys):
    assert main(["package", str(shot_copy)]) == 0
    usdz = shot_copy / "shot.usdz"
    assert f"wrote {usdz}" in capsys.readouterr().out
    # the files the shot folder's composition needs, found by USD itself on the folder
    _layers, assets, _ = UsdUtils.ComputeAllDependencies(str(shot_copy / "shot.usda"))
    textures = {str(a).rsplit("/", 1)[-1] for a in assets}
    assert {"pano_emission.exr", "classroom.jpg"} <= textures
    with zipfile.ZipFile(usdz) as archive:
        names = archive.namelist()
        # usdz: stored, not compressed (the format reads files in place)
        assert all(info.compress_type == zipfile.ZIP_STORED for info in archive.infolist())
    inside = {n.rsplit("/", 1)[-1] for n in names}
    assert textures <= inside, textures - inside
    assert names[0].endswith("shot.usda")
    assert any(n.endswith("emitter_geometry.usdc") for n in names)
    assert any(n.endswith("bunny_geometry.usdc") for n in names)
    assert not list(shot_copy.glob(".*partial*"))  # the temporary file was renamed away

    stage = Usd.Stage.Open(str(usdz))
    _layers, _assets, unresolved = UsdUtils.ComputeAllDependencies(str(usdz))
    assert unresolved == []
    emitter = stage.GetPrimAtPath("/World/DepthLight/Emitter")
    assert len(UsdGeom.Mesh(emitter).GetPointsAttr().Get()) > 1000
    material, _ = UsdShade.MaterialBindingAPI(emitter).ComputeBoundMaterial()
    texture = UsdShade.Shader(material.ComputeSurfaceSource()[0].GetInput("emissiveColor")
                              .GetConnectedSources()[0][0].source.GetPrim())
    resolved = texture.GetInput("file").Get().resolvedPath
    assert resolved.startswith(str(usdz)) and resolved.endswith("pano_emission.exr]")  # inside the package
    assert stage.GetPrimAtPath("/World/Objects/bunny/Geom").IsA(UsdGeom.Mesh)


def test_package_refuses_bad_paths_with_one_line(shot_copy, tmp_path, capsys):
    assert main(["package", str(tmp_path / "nowhere")]) == 1
    assert main(["package", str(shot_copy), "--out", str(tmp_path / "shot.zip")]) == 1
    assert main(["package", str(shot_copy), "--out", str(tmp_path / "missing" / "shot.usdz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("depthlight: error: ") for line in err)
    assert "no shot at" in err[0] and "must end in .usdz" in err[1] and "does not exist" in err[2]
    assert not (shot_copy / "shot.usdz").exists()


def test_existing_package_is_kept_unless_forced(shot_copy, capsys):
    target = shot_copy / "shot.usdz"
    target.write_bytes(b"an earlier package")
    assert main(["package", str(shot_copy)]) == 1
    assert "add --force" in capsys.readouterr().err
    assert target.read_bytes() == b"an earlier package"
    assert main(["package", str(shot_copy), "--force"]) == 0
    assert zipfile.is_zipfile(target)


def test_package_of_a_shot_with_a_missing_texture_is_refused(shot_copy, capsys):
    (shot_copy / "textures" / "pano_emission.exr").unlink()
    assert main(["package", str(shot_copy)]) == 1
    err = capsys.readouterr().err
    assert "pano_emission.exr" in err and len(err.strip().splitlines()) == 1
    assert not (shot_copy / "shot.usdz").exists()


def test_run_package_flag_writes_the_package(photo_file, tmp_path, capsys):
    out = tmp_path / "shot"
    assert main(["--quiet", "run", str(photo_file), "--camera-height", "1.5", "--quality", "draft",
                 "--out", str(out), "--package"]) == 0
    assert zipfile.is_zipfile(out / "shot.usdz")
    assert "shot.usdz" in capsys.readouterr().out  # listed with what the run wrote
    assert Usd.Stage.Open(str(out / "shot.usdz")).GetPrimAtPath("/World/Camera").IsA(UsdGeom.Camera)


def test_package_waits_for_the_shots_writer(shot_copy):
    """A run or render committing swaps the whole shot folder: the package is
    read under the shot's lock, so it waits for a writer to finish."""
    from depthlight_usd.core.lock import ShotLock
    from depthlight_usd.usd.package import package_shot

    with ShotLock(shot_copy.resolve(), log=lambda *_: None):
        worker = threading.Thread(target=package_shot, args=(shot_copy,))
        worker.start()
        time.sleep(1.0)  # packaging this shot takes ~1 s when nothing holds the lock
        assert worker.is_alive() and not (shot_copy / "shot.usdz").exists()
    worker.join(timeout=60)
    assert not worker.is_alive() and (shot_copy / "shot.usdz").is_file()
