"""``depthlight eval --suite hdr``: the metrics against hand-computed values,
a tiny run on made-up panoramas, the one-line error without panoramas, and
the itm calibration recovering a gain law planted in synthetic panoramas.
Nothing here needs ../shared."""

from __future__ import annotations

import json

import numpy as np
import pytest

from depthlight_usd.console.main import main
from depthlight_usd.core import image_io
from depthlight_usd.core.sampling import sphere_mean_radiance
from depthlight_usd.eval import hdr_suite
from depthlight_usd.stages.hdr import inverse_tone_map


# ------------------------------------------------------------------ metrics
def test_a_uniform_panorama_has_energy_L_and_irradiance_pi_L():
    radiance = 0.7
    pano = np.full((64, 128, 3), radiance)
    # the rows' solid angles sum to 4 pi exactly, so the mean radiance is exact
    assert sphere_mean_radiance(pano) == pytest.approx(radiance, rel=1e-12)
    irradiance = hdr_suite.probe_irradiance(pano)
    assert set(irradiance) == {"+x", "-x", "+y", "-y", "+z", "-z"}
    # E(n) = integral of L cos over a hemisphere = pi L for every normal; the pixel sum is a
    # midpoint rule, 1e-3 relative at 128 x 64 (measured 2e-4)
    for name, value in irradiance.items():
        assert value == pytest.approx(np.pi * radiance, rel=1e-3), name


def test_an_estimate_twice_the_truth_gives_ratio_2_and_relative_rmse_1():
    truth = np.full((32, 64, 3), 0.25)
    row = hdr_suite.compare(2.0 * truth, truth)
    assert row["energy_ratio"] == pytest.approx(2.0, rel=1e-12)
    assert row["irradiance_ratio_mean"] == pytest.approx(2.0, rel=1e-12)
    assert row["irradiance_ratio_up"] == pytest.approx(2.0, rel=1e-12)
    # sqrt(mean((2E - E)^2)) / mean(E) with all six E equal
    assert row["irradiance_rel_rmse"] == pytest.approx(1.0, rel=1e-3)
    same = hdr_suite.compare(truth, truth)
    assert same["energy_ratio"] == 1.0 and same["irradiance_rel_rmse"] == 0.0


def test_the_upper_hemisphere_doubled_by_hand():
    """L below the horizon, 2L above: energy 1.5 L; E(up) = 2 pi L, E(down) = pi L,
    each horizontal normal half of each: 1.5 pi L. Ratios against a uniform L:
    up 2, mean (2 + 1 + 4 x 1.5) / 6 = 1.5; differences pi L, 0, 4 x pi L / 2,
    so the relative RMSE is sqrt((1 + 4 / 4) / 6) = 1 / sqrt(3)."""
    truth = np.full((64, 128, 3), 0.4)
    estimate = truth.copy()
    estimate[:32] *= 2.0  # rows v < 0.5: above the horizon
    row = hdr_suite.compare(estimate, truth)
    assert row["energy_ratio"] == pytest.approx(1.5, rel=1e-12)  # the two halves are 2 pi sr each, exactly
    assert row["irradiance_ratio_up"] == pytest.approx(2.0, rel=1e-3)
    assert row["irradiance"]["-y"] == pytest.approx(np.pi * 0.4, rel=1e-3)
    assert row["irradiance_ratio_mean"] == pytest.approx(1.5, rel=1e-3)
    assert row["irradiance_rel_rmse"] == pytest.approx(1 / np.sqrt(3), rel=2e-3)


def test_target_ranges_and_outdoor_names():
    assert hdr_suite.in_target(0.8, False) and hdr_suite.in_target(1.25, False)
    assert not hdr_suite.in_target(0.79, False) and not hdr_suite.in_target(1.3, False)
    assert hdr_suite.in_target(0.5, True) and hdr_suite.in_target(2.0, True) and not hdr_suite.in_target(2.1, True)
    assert hdr_suite.is_outdoor("x/venice_sunset_1k.hdr") and hdr_suite.is_outdoor("kiara_1_dawn.exr")
    assert not hdr_suite.is_outdoor("venice_sunsets.hdr") and not hdr_suite.is_outdoor("vestibule_1k.hdr")
    assert hdr_suite.outdoor_names(["a,b", "c"]) == ("a", "b", "c")
    names = ["vestibule_1k.hdr", "kiara_1_dawn_1k.hdr", "autoshop_01_1k.hdr", "aerodynamics_workshop_1k.hdr",
             "venice_sunset_1k.hdr", "blocky_photo_studio_1k.hdr"]
    small = hdr_suite.pick_panoramas(names, "small")
    assert small == ["aerodynamics_workshop_1k.hdr", "autoshop_01_1k.hdr", "kiara_1_dawn_1k.hdr",
                     "venice_sunset_1k.hdr"]
    assert hdr_suite.pick_panoramas(names, "full") == names


# -------------------------------------------------------------------- suite
def _room(tmp_path, name, light=None, radiance=50.0):
    """A uniform room of radiance 0.3 (linear Rec.709), with a light ``(rows, cols)``
    of ``radiance`` (clipped by any phone exposure) if given."""
    hdr = np.full((64, 128, 3), 0.3, np.float32)
    if light is not None:
        hdr[light] = radiance
    return image_io.write_exr(tmp_path / f"{name}.exr", hdr, force_float=True)


def test_the_suite_on_two_made_up_panoramas(tmp_path, capsys):
    window = _room(tmp_path, "window_room", (slice(20, 30), slice(50, 70)))
    lamp = _room(tmp_path, "lamp_room", (slice(10, 12), slice(100, 102)), radiance=400.0)
    out = tmp_path / "report"
    assert main(["eval", "--suite", "hdr", "--panorama", str(window), "--panorama", str(lamp),
                 "--outdoor", "lamp_room", "--out", str(out)]) == 0
    assert "] 2/2 100 %" in capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    assert results["suite"] == "hdr" and results["itm_defaults"]["light_gain"] > 0
    rows = {r["panorama"]: r for r in results["panoramas"]}
    assert rows["window_room.exr"]["class"] == "indoor" and rows["lamp_room.exr"]["class"] == "outdoor"
    # 200 of 8192 texels, read at the small size's 512 px: the upsampling filter widens the window a little
    assert 200 / 8192 <= rows["window_room.exr"]["clipped_share"] < 1.5 * 200 / 8192
    for row in rows.values():
        assert set(row["columns"]) == {"itm", "itm+light"}
        for column in row["columns"].values():
            numbers = [column[k] for k in ("energy_ratio", "irradiance_ratio_mean", "irradiance_ratio_up",
                                           "irradiance_rel_rmse")]
            assert np.isfinite(numbers).all() and 0.01 < column["energy_ratio"] < 100
            assert column["in_target"] == hdr_suite.in_target(column["energy_ratio"], row["class"] == "outdoor")
    # the window holds 86 % of this room's light (50 over 0.45 sr against 0.3 over the rest, by solid
    # angle); the phone clips it at about 3 times the room's level (exposure 0.5 or so) and itm's gain law
    # for its 0.45 sr gives back at most 20 x (0.01 / 0.45)^0.5 = 3 times that: well under the truth
    assert rows["window_room.exr"]["columns"]["itm"]["energy_ratio"] < 0.5
    summary = (out / "summary.md").read_text()
    assert "window_room" in summary and "in range: itm" in summary
    assert results["summary"]["indoor"]["count"] == 1 and results["summary"]["outdoor"]["count"] == 1


def test_an_unclipped_panorama_comes_back_as_the_truth(tmp_path):
    plain = _room(tmp_path, "plain_room")
    out = tmp_path / "report"
    assert main(["eval", "--suite", "hdr", "--panorama", str(plain), "--out", str(out)]) == 0
    row = json.loads((out / "results.json").read_text())["panoramas"][0]
    assert row["clipped_share"] == 0
    # nothing clipped: itm keeps the linear values, so the estimate is the truth up to 8 bits: rounding to
    # the nearest of 255 sRGB steps near 0.46 moves the linear value by up to half a step, 2.4 x 0.5 / 255 /
    # 0.46 = 1.0 % (d ln L / d E = 2.4 / E for the sRGB curve)
    for column in row["columns"].values():
        assert column["energy_ratio"] == pytest.approx(1.0, abs=0.011)
        assert column["irradiance_rel_rmse"] < 0.011


def test_without_panoramas_and_without_shared_it_says_to_pass_one(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(hdr_suite, "SHARED_HDRI", tmp_path / "no-such-folder")
    out = tmp_path / "report"
    for extra in ([], ["--calibrate"]):
        assert main(["eval", "--suite", "hdr", "--out", str(out), *extra]) == 1
        captured = capsys.readouterr()
        lines = [line for line in captured.err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("depthlight: error: no HDR panoramas")
        assert "--panorama" in lines[0]
        assert not out.exists()


def test_hdr_flags_are_refused_elsewhere(tmp_path, capsys):
    assert main(["eval", "--suite", "hdri", "--calibrate", "--out", str(tmp_path / "r")]) == 1
    assert "--suite hdr" in capsys.readouterr().err
    assert main(["eval", "--suite", "hdr", "--seeds", "1", "--out", str(tmp_path / "r")]) == 1
    assert "--seeds" in capsys.readouterr().err
    for suite in ("hdr", "hdri"):  # the emitter's representation is the scenes suite's alone
        assert main(["eval", "--suite", suite, "--emitter", "uniform", "--out", str(tmp_path / "r")]) == 1
        assert "--emitter" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


# -------------------------------------------------------------- calibration
GAIN, EXPONENT = 12.0, 0.4


def _planted(tmp_path, name, lights, scale=5.0):
    """A panorama whose clipped lights are exactly what itm makes of them with
    light_gain 12, size_exponent 0.4: the exposed image X is grey, 1 in the
    lights' pixels before the gain and ``itm(X)`` after; the background is set
    so that X's geometric-mean luminance is 0.18 (the phone's exposure of
    ``scale x X`` is then ``1 / scale`` and gives X back)."""
    ldr = np.full((64, 128, 3), 0.1, np.float32)
    mask = np.zeros((64, 128), bool)
    for rows, cols in lights:
        mask[rows, cols] = True
    ldr[mask] = 1.0
    lit = inverse_tone_map(ldr, light_gain=GAIN, size_exponent=EXPONENT)[..., 1].astype(np.float64)
    log_background = (mask.size * np.log(0.18) - np.log(lit[mask]).sum()) / (~mask).sum()
    exposed = np.where(mask, lit, np.exp(log_background))
    assert np.exp(log_background) < 0.5 and (lit[mask] > 1.0).all()  # the background is not clipped, the lights are
    return image_io.write_exr(tmp_path / f"{name}.exr", np.repeat(scale * exposed[..., None], 3, axis=-1)
                              .astype(np.float32), force_float=True)


@pytest.fixture
def planted(tmp_path):
    first = _planted(tmp_path, "planted_a", [(slice(30, 32), slice(10, 12)), (slice(20, 28), slice(60, 66))])
    second = _planted(tmp_path, "planted_b", [(slice(33, 34), slice(100, 101)), (slice(12, 16), slice(30, 42))])
    return [first, second]


def test_region_energies_are_the_itm_stage_s_own(planted):
    """The closed form A + (g - 1) B per region matches the energy of the stage's output."""
    from depthlight_usd.core.colour import rec709_to_acescg, srgb_decode
    from depthlight_usd.core.conventions import pixel_solid_angle_sr
    from depthlight_usd.eval.hdri import load_panorama

    truth = load_panorama(planted[0], 128)
    table = hdr_suite.region_table(truth, "a")
    assert len(table["true"]) == 2
    _, ldr = hdr_suite.phone_panorama(truth)
    for gain, exponent in ((20.0, 0.5), (3.0, 1.0)):
        out = inverse_tone_map(rec709_to_acescg(srgb_decode(ldr)).astype(np.float32), light_gain=gain,
                               size_exponent=exponent)
        total = float((out.mean(axis=-1) * pixel_solid_angle_sr(128, 64)).sum())
        closed = table["total_ldr"] + float((hdr_suite.region_energies(table, gain, exponent) - table["base"]).sum())
        assert closed == pytest.approx(total, rel=1e-6)
    # with the planted law the estimate is the truth region by region
    np.testing.assert_allclose(hdr_suite.region_energies(table, GAIN, EXPONENT), table["true"], rtol=1e-5)


def test_calibration_recovers_a_planted_gain_law(planted):
    result = hdr_suite.calibrate_itm(planted, log=lambda *_: None)
    fit = result["all"]
    assert fit["regions"] == 4
    assert fit["light_gain"] == pytest.approx(GAIN, rel=0.05)
    assert fit["size_exponent"] == pytest.approx(EXPONENT, rel=0.05)
    # leave-one-out: each panorama alone (two lights of different sizes) pins both parameters too
    for row in result["panoramas"]:
        assert row["fit_on_others"]["light_gain"] == pytest.approx(GAIN, rel=0.05)
        assert row["fit_on_others"]["size_exponent"] == pytest.approx(EXPONENT, rel=0.05)
        assert row["after"]["median_abs_log"] < 1e-3 < row["before"]["median_abs_log"]
        # the lights exact, the background off by its 8-bit rounding (up to half an sRGB step, 0.7 %)
        assert row["after"]["energy_ratio"] == pytest.approx(1.0, rel=1e-2)
    assert result["alternative"]["objective"] == "panorama"


def test_calibrate_flag_writes_its_report(tmp_path, planted, capsys):
    out = tmp_path / "cal"
    assert main(["eval", "--suite", "hdr", "--calibrate", "--panorama", str(planted[0]), "--panorama",
                 str(planted[1]), "--out", str(out)]) == 0
    assert "fitted on all 2 panoramas" in capsys.readouterr().out
    result = json.loads((out / "calibration.json").read_text())
    # read at the small size's 512 px (upsampled): the planted law holds only roughly there
    assert result["width_px"] == 512 and len(result["panoramas"]) == 2
    assert np.isfinite([result["all"]["light_gain"], result["all"]["size_exponent"]]).all()
    assert "planted_a" in (out / "calibration.md").read_text()


# -------------------------------------------------------------- light-fit prior
def test_leave_one_out_scores_each_panorama_with_the_pick_of_the_others():
    """Three panoramas, two pairs: ``a`` fits panoramas 1 and 2 and misses 3,
    ``b`` the reverse of 1. Held out, each panorama gets the others' best
    pair; the chosen pair is the one most folds picked."""
    from depthlight_usd.eval.light_prior import leave_one_out

    grid = {(1.1, 30): {"p1": 1.0, "p2": 1.05, "p3": 3.0},
            (0.0, 200): {"p1": 2.0, "p2": 1.1, "p3": 1.0}}
    classes = {"p1": "indoor", "p2": "indoor", "p3": "indoor"}
    result = leave_one_out(grid, classes)
    picks = {f["panorama"]: (tuple(f["pick"]), f["energy_ratio"]) for f in result["folds"]}
    # without p1, (0, 200) has RMS log of (1.1, 1.0) < (1.05, 3.0): it is picked and scores p1 at 2.0
    assert picks["p1"] == ((0.0, 200), 2.0)
    assert picks["p2"] == ((0.0, 200), 1.1)   # others p1, p3: (2.0, 1.0) beats (1.0, 3.0)
    assert picks["p3"] == ((1.1, 30), 3.0)    # others p1, p2: (1.0, 1.05) beats (2.0, 1.1)
    assert result["held_out_in_target"] == 1 and result["chosen"] == [0.0, 200] and result["votes"] == 2


def test_the_prior_context_sets_and_restores_the_fit_s_values():
    from depthlight_usd.eval.light_prior import LINEAR_SEEN_PRIOR, light_prior
    from depthlight_usd.lightfit import solve
    from depthlight_usd.stages import light

    before = (dict(light.PRIORS), light.LOG_PRIOR_KINDS, solve.EFFECTIVE_SAMPLES)
    with light_prior(0.0, 200):
        assert light.PRIORS["seen"] == LINEAR_SEEN_PRIOR and light.LOG_PRIOR_KINDS == ()
        assert solve.EFFECTIVE_SAMPLES == 200
    with light_prior(0.7, 60):
        assert light.PRIORS["seen"] == (1.0, 0.7) and light.LOG_PRIOR_KINDS == ("seen",)
    assert (dict(light.PRIORS), light.LOG_PRIOR_KINDS, solve.EFFECTIVE_SAMPLES) == before


def test_tune_light_prior_writes_its_report(tmp_path, capsys):
    """The flag runs the grid (here 2 x 1 on two made-up panoramas) and
    reports every pair, every fold and the choice."""
    from depthlight_usd.eval import light_prior

    window = _room(tmp_path, "window_room", (slice(20, 30), slice(50, 70)))
    lamp = _room(tmp_path, "lamp_room", (slice(10, 12), slice(100, 102)), radiance=400.0)
    result = light_prior.tune_light_prior(tmp_path / "tune", panoramas=[window, lamp], log_sigmas=(0.0, 1.1),
                                          samples=(30,), log=lambda *_: None)
    assert len(result["grid"]) == 2 and len(result["folds"]) == 2
    assert all(np.isfinite(list(cell["energy_ratio"].values())).all() for cell in result["grid"])
    report = (tmp_path / "tune" / "light_prior.md").read_text()
    assert "window_room" in report and "Held out:" in report
    assert json.loads((tmp_path / "tune" / "light_prior.json").read_text())["chosen"] == result["chosen"]
    assert main(["eval", "--suite", "scenes", "--tune-light-prior", "--out", str(tmp_path / "r")]) == 1
    assert "--suite hdr" in capsys.readouterr().err and not (tmp_path / "r").exists()
