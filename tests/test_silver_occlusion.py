"""The silver energy's occlusion option (issue 13): default unchanged, aware mode, plumbing."""

import json

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.energy import SilverEnergy
from handsearch.energy.silver import OCCLUSION_MODES, check_silver_options
from handsearch.regressors import CropBatch, HierForest
from handsearch.search import HSO, build
from handsearch.search.hso import SEARCH_SILVER


@pytest.fixture(scope="module")
def frames():
    return list(generate_frames(6, SyntheticConfig(view="ego"), seed=13))


def _random_points(silver, rng, p=60, k=5):
    width, height = silver._cam[4], silver._cam[5]
    u = rng.uniform(-20, width + 20, (p, k))
    v = rng.uniform(-20, height + 20, (p, k))
    depth = rng.uniform(-10, 900, (p, k))
    return u, v, depth


def _old_terms(silver, u, v, depth, ids):
    """The depth and background terms as written before the occlusion option (frozen)."""
    fx, _, _, _, width, height = silver._cam
    iu = np.clip(np.rint(u), 0, width - 1)
    iv = np.clip(np.rint(v), 0, height - 1)
    off = np.hypot(u - iu, v - iv) * (
        (u < -0.5) | (u > width - 0.5) | (v < -0.5) | (v > height - 0.5)
    )
    iu, iv = iu.astype(np.int64), iv.astype(np.int64)
    background = (silver._bg_px[iv, iu] + off) * np.maximum(depth, 1.0) / fx
    surface = silver._surface[iv, iu]
    thickness = silver.shape.thickness[ids][None, :]
    front = np.maximum(surface - depth, 0.0)
    behind = np.minimum(np.maximum(depth - surface - thickness, 0.0), 40.0)
    return background, front + behind


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_default_terms_are_the_old_terms_bit_for_bit(frames, space):
    rng = np.random.default_rng(0)
    silver = SilverEnergy(frames[0], space=space)
    assert silver.occlusion == "cap" and silver.behind_cap_mm == 40.0
    u, v, depth = _random_points(silver, rng)
    ids = np.array([2, 10, 11, 12, 13])
    for new, old in zip(silver._terms_at(u, v, depth, ids), _old_terms(silver, u, v, depth, ids)):
        np.testing.assert_array_equal(new, old)


@pytest.mark.parametrize("space", ["crop", "sensor"])
@pytest.mark.parametrize("cap", [0.0, 10.0, 40.0])
def test_aware_kernel_equals_its_numpy_twin(frames, space, cap):
    rng = np.random.default_rng(1)
    silver = SilverEnergy(frames[1], space=space, occlusion="aware", behind_cap_mm=cap)
    u, v, depth = _random_points(silver, rng)
    # pixels inside the silhouette, behind the surface: where "aware" differs from "cap"
    ys, xs = np.nonzero(silver._bg_px == 0)
    pick = rng.integers(0, ys.size, 30)
    u[:30, 0], v[:30, 0] = xs[pick], ys[pick]
    depth[:30, 0] = silver._surface[ys[pick], xs[pick]] + 50.0
    ids = np.array([4, 17, 18, 19, 20])
    kernel, twin = silver._terms_at(u, v, depth, ids), silver.reference_terms(u, v, depth, ids)
    for a, b in zip(kernel, twin):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
    assert np.all(kernel[1][:30, 0] == 0.0)  # hidden: no depth charge at all


@pytest.mark.parametrize("space", ["crop", "sensor"])
def test_hidden_joint_is_free_under_aware_and_a_joint_in_front_is_not(frames, space):
    frame = frames[2]
    cap = SilverEnergy(frame, space=space)
    aware = SilverEnergy(frame, space=space, occlusion="aware")
    ys, xs = np.nonzero(cap._bg_px == 0)
    y, x = ys[ys.size // 2], xs[xs.size // 2]  # a pixel inside the silhouette
    joint = 20
    gap = cap.shape.thickness[joint] + 25.0  # 25 mm deeper than the joint's thickness
    s = cap._surface[y, x]
    u, v = np.array([[x, x]], float), np.array([[y, y]], float)
    depth = np.array([[s + gap, s - 20.0]])  # hidden behind the surface; in front of it
    ids = np.array([joint, joint])
    _, d_cap = cap._terms_at(u, v, depth, ids)
    _, d_aware = aware._terms_at(u, v, depth, ids)
    assert d_cap[0, 0] == pytest.approx(25.0)
    assert d_aware[0, 0] == 0.0
    assert d_cap[0, 1] == d_aware[0, 1] == pytest.approx(20.0)


def test_aware_still_charges_behind_outside_the_silhouette(frames):
    silver = SilverEnergy(frames[3], occlusion="aware")
    ys, xs = np.nonzero(silver._bg_px > 3)
    y, x = ys[0], xs[0]
    depth = np.array([[silver._surface[y, x] + silver.shape.thickness[0] + 100.0]])
    _, d = silver._terms_at(np.array([[x]], float), np.array([[y]], float), depth, np.array([0]))
    assert d[0, 0] == pytest.approx(40.0)


@pytest.mark.parametrize(
    "options, named",
    [
        ({"occlusion": "hidden"}, "'hidden'"),
        ({"behind_cap_mm": -1.0}, "behind_cap_mm"),
        ({"behind_cap_mm": float("nan")}, "behind_cap_mm"),
        ({"behind_cap_mm": "lots"}, "behind_cap_mm"),
        ({"cap": 3.0}, "'cap'"),
    ],
)
def test_bad_silver_options_are_refused_by_name(frames, options, named):
    with pytest.raises(ValueError, match=named):
        check_silver_options(options)
    with pytest.raises(ValueError, match=named):
        HSO(None, "pso", silver_options=options)  # refused before any frame is seen
    if "cap" not in options:
        with pytest.raises(ValueError, match=named):
            SilverEnergy(frames[0], **options)


def test_options_reach_every_frames_silver_energy(frames, monkeypatch):
    import handsearch.search.hso as hso_module

    made = []
    real = hso_module.SilverEnergy

    def recording(*args, **kwargs):
        made.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(hso_module, "SilverEnergy", recording)
    model = HierForest(trees=1, depth=4, features=20).fit(CropBatch.from_frames(frames))
    options = {"occlusion": "aware", "behind_cap_mm": 5.0}
    hso = HSO(model, "pso", chains=2, samples=6, silver_options=options)
    hso.estimate(frames[:2], rng=0)
    assert len(made) == 2
    assert all(k["occlusion"] == "aware" and k["behind_cap_mm"] == 5.0 for k in made)
    pipeline, _ = build(regressor=model, optimizer="pso", silver_options=options)
    assert pipeline.silver_options == options


def test_cli_choices_match_the_modes():
    from handsearch.cli.parsers.run import SEARCH_BEHIND_CAP_MM, SILVER_OCCLUSION

    assert SILVER_OCCLUSION == OCCLUSION_MODES
    assert SEARCH_BEHIND_CAP_MM == SEARCH_SILVER["behind_cap_mm"]


def test_hsos_search_caps_the_behind_charge_at_its_own_default_unless_told(frames):
    """The search charges 5 mm at most behind the surface; SilverEnergy's own default
    (the environments' reward) stays 40; an explicit option wins; grid cells record it."""
    from handsearch.search.grid import Cell, _config

    assert SEARCH_SILVER == {"behind_cap_mm": 5.0}
    assert SilverEnergy(frames[0]).behind_cap_mm == 40.0
    assert HSO(None, "pso").silver_options == {"behind_cap_mm": 5.0}
    assert HSO(None, "pso", silver_options={"behind_cap_mm": 40.0}).silver_options == {
        "behind_cap_mm": 40.0
    }
    assert HSO(None, "pso", silver_options={"occlusion": "aware"}).silver_options == {
        "behind_cap_mm": 5.0, "occlusion": "aware"
    }  # fmt: skip
    assert _config(Cell("HS_CO_P", 100, 150), "synthetic:third:test", 4, 0)["silver"] == (
        SEARCH_SILVER
    )


def test_run_flag_reaches_metrics_config(tmp_path, monkeypatch, capsys):
    from handsearch.regressors.zoo import default_model_path

    if not default_model_path("forest").is_file():
        pytest.skip("no shipped forest model")
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "run"
    assert main(["run", "--variant", "HS_FO_P", "--frames", "2", "--N", "2", "--M", "6",
                 "--silver-occlusion", "aware", "--silver-behind-cap", "12",
                 "--near", "background", "--golden-tau", "30", "--golden-background", "10",
                 "--golden-thickness", "default", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    config = json.loads((out / "metrics.json").read_text())["config"]
    assert config["silver_options"] == {"occlusion": "aware", "behind_cap_mm": 12.0,
                                        "near": "background"}  # fmt: skip
    assert config["golden_options"] == {"arm": "count", "near": "background", "tau_mm": 30.0,
                                        "background_mm": 10.0, "thickness": "default"}  # fmt: skip


@pytest.mark.parametrize(
    "flags, named",
    [(["--silver-occlusion", "hidden"], "--silver-occlusion"),
     (["--silver-behind-cap", "-3"], "--silver-behind-cap"),
     (["--silver-behind-cap", "nan"], "--silver-behind-cap"),
     (["--near", "far"], "--near")],
)  # fmt: skip
def test_bad_run_flags_exit_2_naming_the_flag(tmp_path, capsys, flags, named):
    assert main(["run", "--frames", "1", "--out", str(tmp_path / "r"), *flags]) == 2
    assert named in capsys.readouterr().err
