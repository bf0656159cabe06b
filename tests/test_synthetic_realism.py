"""The realism options of the synthetic generator (issue 13, step 1).

Forearm, per-bone hand shapes, sensor presets and a background plane: each an option
of SyntheticConfig, off by default. The default frames and recipes must stay exactly
those of the generator before the options existed (the shipped models were trained on
them): the digests and recipe texts below were computed with that code.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import ndimage
from scipy.spatial.transform import Rotation

from handsearch.camera import Camera
from handsearch.cli import main
from handsearch.data.frame import Frame
from handsearch.data.scene import ARM_REDRAWS, ArmDraw, ArmModel, BackgroundModel
from handsearch.data.sensor import (
    REAL_SENSORS,
    SENSOR_PRESETS,
    RealisticSensor,
    SensorModel,
    sensor_name,
    sensor_preset,
)
from handsearch.data.shards import ShardDataset, ShardError, read_shard, write_shard
from handsearch.data.synthetic import SyntheticConfig, generate_frame, generate_frames, synthesize
from handsearch.hand.kinematics import forward_kinematics
from handsearch.hand.shape import HandShape, ShapeModel
from handsearch.hand.spheres import FOREARM_LABEL, build_spheres, forearm_chain
from handsearch.render.poses import hand_inside, render_poses
from handsearch.render.rasterize import render_spheres
from handsearch.render.visibility import part_pixel_counts, visibility_from_parts

ICVL = Camera.preset("icvl")


# --- the defaults are today's generator, bit for bit ---------------------------------

# sha256 of (depth, joints, visible, parts, params, shape vector) of frames 0 and 1 of
# seed 3, computed before the realism options were added (x86-64, NumPy/Numba of the
# project's lock).
_REFERENCE = {
    "third": [
        "12eb8b03c4881844ef3213ebfe72ca42bb37661a038114fba67655daa57174a8",
        "15a338cb1ac671dba81d4b5473b5d4b3f6754261e4a32182c21fb40d539946aa",
    ],
    "ego": [
        "9a52c3fc9f80819682be92e8fd9cf94df4fd7797a97ac03f84897861ace1fab1",
        "07f1c524c2c12423d0caee0ecf30fc02c147db1c399fb95f9932f7b184ab8d18",
    ],
    "full": [
        "fd29de4d52706637b7ea0d39afaaa06636e68fba1898b0d67f742b0fcaba3479",
        "356980059c180ba0fe9e0875bdef2b480dc4cdb1848d491c4db213e458f49560",
    ],
    "ego-forearm": [
        "7ed8aaad7587169e4412249e48617f317dead22de1a08fd5071e18acbb44d855",
        "6dedfd0b6be4669427c5deb5ce43007928185b968b0bd2eaa72ed3b1eb3b6a62",
    ],
}
# The same for ego frames of seed 5 with 2 alternatives (+ sha256 of alt_joints).
_REFERENCE_ALT = [
    "06c84dfebbea7c920b4a6653eb34820029ef5a2012564f817b1880df11e77575"
    "38db651f03fa2a5cb1cb7418e2ab9c43da9fbba70a380c7a7724725b1da09225",
    "8a42e547b5870e8b437992988d997b446f16720147bfe95238a012b718f66476"
    "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855",
]
# synth.json of `synthesize(dir, 3, SyntheticConfig(view="ego"), seed=2, shard_size=2)`.
_REFERENCE_RECIPE = {
    "generator": "handsearch synthetic",
    "view": "ego",
    "seed": 2,
    "camera": [240.99, 240.96, 160.0, 120.0, 320, 240],
    "sensor": {"noise_mm": 1.0, "missing": 0.02, "edge_missing": 0.3, "quantize_mm": 1.0},
    "scale_range": [0.85, 1.15],
    "fill": [0.5, 0.85],
    "forearm": False,
    "shard_size": 2,
}


def _digest(frame: Frame) -> str:
    h = hashlib.sha256()
    for a in (frame.depth, frame.joints, frame.visible, frame.parts, frame.params):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(frame.shape.to_vector().tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("name", sorted(_REFERENCE))
def test_default_frames_are_those_of_the_generator_before_the_options(name):
    view, _, forearm = name.partition("-")
    config = SyntheticConfig(view=view, forearm=bool(forearm))
    assert [_digest(f) for f in generate_frames(2, config, seed=3)] == _REFERENCE[name]
    assert config.sensor == SensorModel() and config.sensors == (SensorModel(),)


def test_default_alternatives_are_those_of_the_generator_before_the_options():
    frames = generate_frames(2, SyntheticConfig(view="ego", alternatives=2), seed=5)
    got = [_digest(f) + hashlib.sha256(f.alt_joints.tobytes()).hexdigest() for f in frames]
    assert got == _REFERENCE_ALT


def test_default_recipe_is_todays_and_old_directories_resume(tmp_path):
    config = SyntheticConfig(view="ego")
    synthesize(tmp_path, 3, config, seed=2, shard_size=2)
    assert json.loads((tmp_path / "synth.json").read_text()) == _REFERENCE_RECIPE
    # A directory written before the options existed (its synth.json byte for byte):
    # it resumes, and the missing shard is made again identically.
    (tmp_path / "synth.json").write_text(json.dumps(_REFERENCE_RECIPE, indent=2) + "\n")
    before = ShardDataset(tmp_path)[2].depth.copy()
    (tmp_path / "shard-00001.npz").unlink()
    again = synthesize(tmp_path, 3, config, seed=2, shard_size=2)
    np.testing.assert_array_equal(again[2].depth, before)


@pytest.mark.parametrize(
    "options",
    [
        {"arm": ArmModel()},
        {"arm": ArmModel(length_mm=(0.0, 100.0))},
        {"shape": ShapeModel()},
        {"sensor": "structured-light"},
        {"sensor": "random"},
        {"background": BackgroundModel(probability=0.3)},
    ],
    ids=lambda o: "-".join(f"{k}={v!r}"[:24] for k, v in o.items()),
)
def test_the_recipe_records_each_option_and_refuses_to_resume_with_others(tmp_path, options):
    synthesize(tmp_path, 2, SyntheticConfig(view="third", **options), seed=0, shard_size=2)
    recipe = json.loads((tmp_path / "synth.json").read_text())
    assert recipe != {**_REFERENCE_RECIPE, "view": "third", "seed": 0}
    synthesize(tmp_path, 2, SyntheticConfig(view="third", **options), seed=0, shard_size=2)
    with pytest.raises(ShardError, match="other settings"):
        synthesize(tmp_path, 2, SyntheticConfig(view="third"), seed=0, shard_size=2)


def test_legacy_and_clean_presets_record_todays_sensor_numbers(tmp_path):
    synthesize(tmp_path, 1, SyntheticConfig(view="ego", sensor="legacy"), seed=2, shard_size=2)
    recipe = json.loads((tmp_path / "synth.json").read_text())
    assert recipe == {**_REFERENCE_RECIPE, "shard_size": 2}
    assert sensor_preset("legacy") == SensorModel()
    assert sensor_preset("clean").describe() == {
        "noise_mm": 0.0,
        "missing": 0.0,
        "edge_missing": 0.0,
        "quantize_mm": 0.0,
    }


# --- forearm ----------------------------------------------------------------------


def _hand(rotation: np.ndarray) -> tuple[np.ndarray, HandShape]:
    shape = HandShape.default()
    params = np.zeros(26)
    params[:3] = Rotation.from_matrix(rotation).as_rotvec()
    params[5] = 500.0
    return forward_kinematics(params, shape), shape


@given(
    length=st.floats(0.0, 300.0),
    flexion=st.floats(-70.0, 70.0),
    deviation=st.floats(-20.0, 35.0),
    wrist_radius=st.floats(0.85, 1.0),
    aspect=st.floats(1.0, 1.6),
    seed=st.integers(0, 2**16),
)
def test_arm_chain_leaves_the_wrist_in_the_drawn_direction(
    length, flexion, deviation, wrist_radius, aspect, seed
):
    rotation = Rotation.random(rng=np.random.default_rng(seed)).as_matrix()
    joints, shape = _hand(rotation)
    draw = ArmDraw(length, wrist_radius, 1.5, aspect, 1.1, flexion, deviation)
    centers, radii = draw.spheres(joints, rotation, shape)
    direction, width, dorsal = draw.geometry(joints, rotation)
    natural = (joints[0] - joints[3]) / np.linalg.norm(joints[0] - joints[3])
    # flexion turns the arm towards the palm side, deviation towards the little finger
    phi, psi = np.deg2rad(flexion), np.deg2rad(deviation)
    assert direction @ natural == pytest.approx(np.cos(phi) * np.cos(psi), abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(direction), 1.0)
    assert abs(direction @ width) < 1e-9 and abs(direction @ dorsal) < 1e-9
    r0 = wrist_radius * shape.thickness[0] / 2
    if length < 0.5 * r0:
        assert radii.size == 0
        return
    along = (centers - joints[0]) @ direction
    across = centers - joints[0] - along[:, None] * direction
    assert along.min() == pytest.approx(0.5 * r0)  # attached: inside the wrist sphere
    assert along.max() == pytest.approx(length)  # the wrist is 500 mm away: never cut
    widest = max(aspect, 1.1) - 1  # the half-width over the half-thickness, minus one
    assert np.all(np.linalg.norm(across, axis=1) <= radii * widest + 1e-6)
    assert np.all(radii >= r0 - 1e-9)  # widens away from the wrist


def test_arm_chain_is_a_flattened_two_row_stadium_and_stops_near_the_camera():
    wrist, direction, width = np.array([0, 0, 400.0]), np.array([0, 1.0, 0]), np.array([1.0, 0, 0])
    c, r = forearm_chain(wrist, direction, width, 200.0, radius=(18, 30), aspect=(1.5, 1.0))
    assert c.shape[0] == r.shape[0] and c.shape[0] % 2 == 0
    first = np.argmin(c[:, 1])
    assert abs(c[first, 0]) == pytest.approx(9.0, rel=0.02)  # r·(a - 1) near the wrist
    toward = np.array([0, 0, -1.0])
    c, r = forearm_chain(
        wrist, toward, width, 400.0, radius=(18, 30), aspect=(1.3, 1.0), min_z_mm=50
    )
    assert np.all(c[:, 2] - r >= 50) and c[:, 2].min() < 120
    assert (
        forearm_chain(wrist, direction, width, 5.0, radius=(18, 30), aspect=(1.3, 1))[1].size == 0
    )
    with pytest.raises(ValueError, match="forearm length must be finite"):
        forearm_chain(wrist, direction, width, np.nan, radius=(18, 30), aspect=(1.3, 1))


@pytest.mark.parametrize("view", ["third", "ego"])
def test_arm_frames_keep_the_hand_inside_and_label_the_arm(view):
    config = SyntheticConfig(view=view, arm=ArmModel(length_mm=(150.0, 300.0)), sensor="clean")
    border_hits = 0
    for frame in generate_frames(6, config, seed=21):
        arm = frame.meta["arm"]
        assert (
            150 <= arm["length_mm"] <= 300 and arm["visible_length_mm"] <= arm["length_mm"] + 1e-6
        )
        hand = (frame.parts >= 0) & (frame.parts < FOREARM_LABEL)
        edge = np.zeros_like(hand)
        edge[[0, -1], :] = edge[:, [0, -1]] = True
        assert not (hand & edge).any()  # the hand lies inside the image
        spheres = build_spheres(frame.joints, frame.shape)
        assert hand_inside(spheres.centers[0], spheres.radii[0], frame.camera)
        arm_px = frame.parts == FOREARM_LABEL
        assert arm_px.sum() > 50
        border_hits += bool((arm_px & edge).any())
        # the arm joins the wrist: arm pixels next to the hand's pixels
        assert (ndimage.binary_dilation(hand, iterations=2) & arm_px).any()
    assert border_hits >= 1  # the arm may leave the image


def test_in_ego_frames_a_long_arm_comes_towards_the_camera_or_leaves_the_image():
    config = SyntheticConfig(view="ego", arm=ArmModel(length_mm=(250.0, 300.0)), sensor="clean")
    toward = 0
    frames = list(generate_frames(12, config, seed=4))
    for frame in frames:
        far = np.array(frame.meta["arm"]["far_end"])
        u, v, _ = ICVL.xyz_to_uvd(far) if far[2] > 0 else (-1, -1, 0)
        outside = not (0 <= u < ICVL.width and 0 <= v < ICVL.height)
        toward += bool(far[2] < frame.joints[0, 2] or outside)
    # measured on 300 frames (seed 100, README): 0.977; here a handful
    assert toward / len(frames) >= 0.75


def _hidden_by_arm(frame: Frame) -> float:
    """The fraction of the hand's own pixels the arm covers (clean sensor, no background)."""
    spheres = build_spheres(frame.joints, frame.shape)
    hand, _ = render_spheres(spheres.centers, spheres.radii, spheres.labels, frame.camera)
    inside = hand[0] > 0
    return float((inside & (frame.parts == FOREARM_LABEL)).sum()) / inside.sum()


def test_the_arm_hides_at_most_half_of_the_hand_and_is_turned_only_when_it_would():
    # long egocentric arms: without the limit, many of them cross in front of the hand
    limited = SyntheticConfig(view="ego", arm=ArmModel(length_mm=(250.0, 300.0)), sensor="clean")
    free = SyntheticConfig(view="ego", arm=ArmModel(length_mm=(250.0, 300.0), max_hidden=1.0),
                           sensor="clean")  # fmt: skip
    turned = 0
    for i in range(16):
        a = generate_frame(limited, np.random.default_rng([3, i]))
        b = generate_frame(free, np.random.default_rng([3, i]))
        assert b.meta["arm"]["turns"] == 0
        turns = a.meta["arm"]["turns"]
        assert 0 <= turns <= ARM_REDRAWS
        if turns == 0:  # within the limit at once: no draw more, the very same frame
            np.testing.assert_array_equal(a.depth, b.depth)
            assert a.meta["arm"] == b.meta["arm"]
        else:
            turned += 1
            assert _hidden_by_arm(b) > 0.5  # the free arm did hide more than half
            if turns < ARM_REDRAWS:
                assert _hidden_by_arm(a) <= 0.5
            # only the arm's angles were drawn again
            keep = ("length_mm", "wrist_radius", "far_radius", "wrist_aspect", "far_aspect")
            assert all(a.meta["arm"][k] == b.meta["arm"][k] for k in keep)
            np.testing.assert_array_equal(a.joints, b.joints)
    assert turned >= 1


def test_an_arm_that_cannot_keep_clear_of_the_hand_keeps_its_least_hiding_turn():
    config = SyntheticConfig(view="ego", arm=ArmModel(length_mm=(250.0, 300.0), max_hidden=0.0),
                             sensor="clean")  # fmt: skip
    frame = generate_frame(config, np.random.default_rng([3, 1]))
    assert frame.meta["arm"]["turns"] == ARM_REDRAWS  # the arm always covers some wrist
    assert _hidden_by_arm(frame) < 0.5


def test_visibility_and_part_counts_ignore_the_forearm_label():
    frame = generate_frame(
        SyntheticConfig(view="ego", arm=ArmModel(length_mm=(250.0, 300.0))),
        np.random.default_rng([9, 0]),
    )
    arm = frame.parts == FOREARM_LABEL
    assert arm.any()
    counts = part_pixel_counts(frame.parts)[0]
    assert counts.sum() == ((frame.parts >= 0) & ~arm).sum()
    without = visibility_from_parts(
        np.where(arm, -1, frame.parts), np.where(arm, 0, frame.depth), ICVL, frame.shape
    )
    np.testing.assert_array_equal(frame.visible, without)
    np.testing.assert_array_equal(
        visibility_from_parts(frame.parts, frame.depth, ICVL, frame.shape), frame.visible
    )


def test_forearm_label_survives_shards(tmp_path):
    frame = generate_frame(
        SyntheticConfig(view="third", arm=ArmModel(length_mm=(200.0, 300.0))),
        np.random.default_rng([2, 0]),
    )
    write_shard(tmp_path / "s.npz", [frame])
    back = read_shard(tmp_path / "s.npz")[0]
    np.testing.assert_array_equal(back.parts, frame.parts)
    assert (back.parts == FOREARM_LABEL).any()
    with pytest.raises(ValueError, match=r"part labels must be in -1\.\.21"):
        Frame(depth=frame.depth, camera=ICVL, parts=np.full(frame.depth.shape, 22, np.int8))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"forearm": True, "arm": ArmModel()}, "two forearm models"),
        ({"alternatives": 2, "arm": ArmModel()}, "alternatives need the plain scene"),
        ({"alternatives": 2, "background": BackgroundModel()}, "alternatives need the plain"),
        ({"shape": ShapeModel(), "scale_range": (0.9, 1.1)}, "scale_range is the legacy"),
        ({"sensor": "kinect"}, "unknown sensor preset 'kinect'"),
    ],
)
def test_conflicting_or_unknown_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SyntheticConfig(view="third", **kwargs)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: ArmModel(length_mm=(300.0, 100.0)), r"ArmModel\.length_mm"),
        (lambda: ArmModel(length_mm=(-1.0, 100.0)), r"ArmModel\.length_mm"),
        (lambda: ArmModel(flexion_deg=(-95.0, 0.0)), r"ArmModel\.flexion_deg"),
        (lambda: ArmModel(wrist_aspect=(0.5, 1.0)), r"ArmModel\.wrist_aspect"),
        (lambda: ArmModel(length_mm=5.0), r"ArmModel\.length_mm must be a range"),
        (lambda: ArmModel(max_hidden=1.5), r"ArmModel\.max_hidden must be a fraction"),
        (lambda: ArmModel(max_hidden="half"), r"ArmModel\.max_hidden must be a fraction"),
        (lambda: ArmModel(max_hidden=np.nan), r"ArmModel\.max_hidden must be a fraction"),
        (lambda: ArmModel(max_hidden=True), r"ArmModel\.max_hidden must be a fraction"),
        (lambda: BackgroundModel(probability=1.5), r"BackgroundModel\.probability"),
        (lambda: BackgroundModel(coverage=(0.5, 2.0)), r"BackgroundModel\.coverage"),
        (lambda: BackgroundModel(tilt_deg=-3.0), r"BackgroundModel\.tilt_deg"),
        (lambda: ShapeModel(size=(1.2, 0.8)), r"ShapeModel\.size"),
        (lambda: ShapeModel(finger=1.5), r"ShapeModel\.finger"),
        (lambda: ShapeModel(thickness=(np.nan, 1.0)), r"ShapeModel\.thickness"),
        (lambda: SensorModel(missing=1.5), r"SensorModel\.missing"),
        (lambda: SensorModel(noise_mm=-1.0), r"SensorModel\.noise_mm"),
        (lambda: RealisticSensor(flying=2.0), r"RealisticSensor\.flying"),
        (lambda: RealisticSensor(hole_radius_px=(3.0, 1.0)), r"RealisticSensor\.hole_radius_px"),
        (lambda: RealisticSensor(quantize_power=1.0), r"RealisticSensor\.quantize_power"),
    ],
)
def test_bad_model_settings_name_the_setting(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_a_wrong_type_of_option_names_the_field():
    with pytest.raises(TypeError, match=r"SyntheticConfig\.arm must be a ArmModel"):
        SyntheticConfig(arm=(0, 300))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"SyntheticConfig\.sensor must be"):
        SyntheticConfig(sensor=3)  # type: ignore[arg-type]


# --- hand shape ---------------------------------------------------------------------


def test_shape_model_varies_palm_width_length_and_fingers_separately():
    model = ShapeModel()
    rng = np.random.default_rng(0)
    base = HandShape.default()
    rows = []
    for _ in range(400):
        shape = model.sample(rng)
        length = np.ptp(shape.palm[:, 1]) / np.ptp(base.palm[:, 1])
        width = np.ptp(shape.palm[2:, 0]) / np.ptp(base.palm[2:, 0])
        fingers = (shape.bone_lengths.sum(1) / base.bone_lengths.sum(1)) / shape.scale
        thick = np.median(shape.thickness / base.thickness) / shape.scale
        rows.append((shape.scale, length, width, *fingers, thick))
        assert 0.85 <= shape.scale <= 1.2
    rows = np.array(rows)
    scale, length, width, thick = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 8]
    fingers = rows[:, 3:8]
    assert scale.min() < 0.87 and scale.max() > 1.18
    assert np.ptp(width / length) > 0.15  # the palm's proportions vary
    assert np.all((fingers > 0.9 * 0.94 - 1e-9) & (fingers < 1.1 * 1.06 + 1e-9))
    assert np.ptp(fingers[:, 0] / fingers[:, 1]) > 0.15  # each finger its own factor
    assert thick.min() < 0.9 and thick.max() > 1.1
    # the legacy draw keeps one scale: width / length stays within its ±5 % per row
    legacy = [HandShape.random(rng) for _ in range(100)]
    ratio = [np.ptp(s.palm[2:, 0]) / np.ptp(s.palm[:, 1]) for s in legacy]
    assert np.ptp(ratio) / np.mean(ratio) < np.ptp(width / length) / np.mean(width / length)


def test_shape_model_frames_are_reproducible_and_inside_the_image():
    config = SyntheticConfig(view="third", shape=ShapeModel())
    a = list(generate_frames(3, config, seed=8))
    b = next(generate_frames(1, config, seed=8, start=2))
    np.testing.assert_array_equal(a[2].depth, b.depth)
    np.testing.assert_array_equal(a[2].shape.to_vector(), b.shape.to_vector())
    for frame in a:
        assert not (frame.depth[[0, -1]].any() or frame.depth[:, [0, -1]].any())


# --- sensor presets -----------------------------------------------------------------


def _plane(z: float, size: int = 64) -> tuple[np.ndarray, np.ndarray, Camera]:
    camera = Camera(100.0, 100.0, size / 2, size / 2, size, size)
    depth = np.full((size, size), z, dtype=np.float32)
    return depth, np.zeros((size, size), np.int8), camera


def test_presets_are_named_and_unknown_names_listed():
    assert SENSOR_PRESETS == ("legacy", "clean", *REAL_SENSORS)
    for name in SENSOR_PRESETS:
        assert sensor_name(SensorModel.preset(name)) == name
    assert sensor_name(SensorModel(noise_mm=3.0)) == "custom"
    with pytest.raises(ValueError, match="unknown sensor preset 'tof'; known presets: legacy"):
        SensorModel.preset("tof")


def test_clean_preset_keeps_the_rendering():
    frame = generate_frame(SyntheticConfig(view="third", sensor="clean"), np.random.default_rng(1))
    depth, _ = render_poses(frame.joints[None], ICVL, frame.shape)
    assert np.mean(np.abs(frame.depth - depth[0]) < 1e-3) > 0.995
    np.testing.assert_array_equal(frame.depth > 0, frame.parts >= 0)


@pytest.mark.parametrize(("power", "ratio"), [(2.0, 4.0), (1.0, 2.0)])
def test_noise_grows_with_depth_to_the_given_power(power, ratio):
    sensor = RealisticSensor(
        noise_mm=2.0, missing=0, edge_missing=0, quantize_mm=0, noise_power=power, edge_jump_mm=0
    )
    spread = []
    for z in (400.0, 800.0):
        depth, parts, camera = _plane(z)
        out, _ = sensor.apply(depth, parts, np.random.default_rng(0), camera=camera)
        spread.append(out[4:-4, 4:-4].std())
    assert spread[0] == pytest.approx(2.0, rel=0.1)
    assert spread[1] / spread[0] == pytest.approx(ratio, rel=0.1)


def test_disparity_quantisation_step_grows_with_depth_squared():
    sensor = RealisticSensor(
        noise_mm=3.0, missing=0, edge_missing=0, quantize_mm=1.0, quantize_power=2.0
    )
    steps = []
    for z in (400.0, 800.0):
        depth, parts, camera = _plane(z)
        out, _ = sensor.apply(depth, parts, np.random.default_rng(0), camera=camera)
        levels = np.unique(out[out > 0])
        steps.append(np.median(np.diff(levels)))
    assert steps[0] == pytest.approx(1.0, rel=0.05)
    assert steps[1] == pytest.approx(4.0, rel=0.05)


def test_flying_pixels_lie_between_the_hand_and_up_to_200_mm_behind():
    depth, parts, camera = _plane(400.0)
    depth[:] = 0
    depth[16:48, 16:48] = 400.0
    parts[:] = -1
    parts[16:48, 16:48] = 5
    sensor = RealisticSensor(noise_mm=0, missing=0, edge_missing=0, quantize_mm=0, flying=1.0)
    out, labels = sensor.apply(depth, parts, np.random.default_rng(0), camera=camera)
    ring = ndimage.binary_dilation(depth > 0) & ~(depth > 0)
    assert np.all(out[ring] > 400) and np.all(out[ring] <= 600) and out[ring].std() > 20
    assert np.all(labels[ring] == -1)  # not the hand
    inner = ndimage.binary_erosion(depth > 0, iterations=2)
    assert np.all(out[inner] == 400) and np.all(labels[inner] == 5)
    assert np.all(out[(depth == 0) & ~ring] == 0)


def test_hole_blobs_are_connected_and_sized():
    camera = Camera(240.0, 240.0, 160.0, 48.0, 320, 96)  # pixel sizes are for 320 columns
    parts = np.zeros(camera.shape, np.int8)
    flat = np.full(camera.shape, 400.0, np.float32)
    # a steep surface, every pixel at 84° (z = z0·exp(k·u): slope k·fx = 9.6)
    steep = (300 * np.exp(0.04 * np.arange(320)))[None, :].repeat(96, 0).astype(np.float32)
    sensor = RealisticSensor(
        noise_mm=0,
        missing=0,
        edge_missing=0,
        quantize_mm=0,
        hole_oblique=0.01,
        hole_radius_px=(2.0, 3.0),
    )
    out, _ = sensor.apply(flat, parts, np.random.default_rng(3), camera=camera)
    assert (out > 0).all()  # a surface facing the camera: no holes
    out, _ = sensor.apply(steep, parts, np.random.default_rng(3), camera=camera)
    blobs, count = ndimage.label(out == 0)
    sizes = np.bincount(blobs.ravel())[1:]
    assert count >= 50 and np.median(sizes) >= 9  # blobs, not isolated pixels


def test_projector_shadow_falls_right_of_a_nearer_surface():
    depth, parts, camera = _plane(600.0)
    depth[20:44, 10:30] = 400.0
    sensor = RealisticSensor(
        noise_mm=0, missing=0, edge_missing=0, quantize_mm=0, shadow_baseline_mm=75.0
    )
    out, _ = sensor.apply(depth, parts, np.random.default_rng(0), camera=camera)
    width = camera.fx * 75.0 * (1 / 400 - 1 / 600)  # 6.25 px
    row = out[32]
    shadow = np.flatnonzero(row == 0)
    assert shadow.min() == 30 and shadow.max() < 37 and shadow.size == pytest.approx(width, abs=1.5)
    assert (out[:, :30] > 0).all() and (out[:20] > 0).all()


def test_realistic_sensor_needs_the_camera():
    depth, parts, _ = _plane(400.0)
    with pytest.raises(ValueError, match="needs the camera"):
        sensor_preset("time-of-flight").apply(depth, parts, np.random.default_rng(0))


# --- background ---------------------------------------------------------------------


def test_background_plane_lies_behind_the_hand_and_keeps_the_hand_labels():
    config = SyntheticConfig(view="third", sensor="clean", background=BackgroundModel())
    for frame in generate_frames(4, config, seed=6):
        assert frame.meta["background"]["distance_mm"] >= 50
        plane = (frame.parts == -1) & (frame.depth > 0)
        assert plane.any()
        params = frame.params.astype(np.float64)
        joints = forward_kinematics(params, frame.shape)
        depth, parts = render_poses(joints[None], ICVL, frame.shape)
        hand = parts[0] >= 0
        assert np.mean(frame.parts[hand] == parts[0][hand]) > 0.99
        assert np.mean(np.abs(frame.depth[hand] - depth[0][hand]) < 1.0) > 0.99


def test_background_probability_is_a_fraction_of_frames():
    config = SyntheticConfig(view="third", background=BackgroundModel(probability=0.3))
    with_plane = [("background" in f.meta) for f in generate_frames(30, config, seed=2)]
    assert 3 <= sum(with_plane) <= 16


# --- all on -------------------------------------------------------------------------


def test_realistic_turns_everything_on_and_is_reproducible():
    config = SyntheticConfig.realistic("ego")
    assert config.arm == ArmModel() and config.shape == ShapeModel()
    assert config.background == BackgroundModel(probability=0.3)
    assert [sensor_name(s) for s in config.sensors] == list(REAL_SENSORS)
    assert SyntheticConfig.realistic("third", background=None).background is None
    a = list(generate_frames(3, config, seed=1))
    b = list(generate_frames(3, config, seed=1))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.parts, y.parts)
        assert x.meta["sensor"] in REAL_SENSORS
    np.testing.assert_array_equal(
        next(generate_frames(1, config, seed=1, start=2)).depth, a[2].depth
    )


def test_cli_synth_realistic_and_its_options(tmp_path, capsys):
    out = tmp_path / "real"
    argv = ["data", "synth", "--frames", "2", "--view", "ego", "--realistic", "--quiet"]
    assert main([*argv, "--out", str(out)]) == 0
    assert "forearm 0-300 mm hiding at most 50% of the hand" in capsys.readouterr().out
    recipe = json.loads((out / "synth.json").read_text())
    assert recipe["arm"]["length_mm"] == [0.0, 300.0] and recipe["background"]["probability"] == 0.3
    assert "shape_model" in recipe and "drawn_per_frame" in recipe["sensor"]
    custom = tmp_path / "custom"
    options = ["--arm-length", "0,120", "--sensor", "time-of-flight", "--shape", "per-bone"]
    assert main([*argv[:6], *options, "--background", "0", "--quiet", "--out", str(custom)]) == 0
    recipe = json.loads((custom / "synth.json").read_text())
    assert recipe["arm"]["length_mm"] == [0.0, 120.0] and "background" not in recipe
    assert recipe["sensor"]["preset"] == "time-of-flight"
    assert recipe["arm"]["max_hidden"] == 0.5
    capsys.readouterr()
    free = tmp_path / "free"
    assert main([*argv, "--arm-max-hidden", "1", "--out", str(free)]) == 0
    assert "hiding at most" not in capsys.readouterr().out
    recipe = json.loads((free / "synth.json").read_text())
    assert "max_hidden" not in recipe["arm"] and recipe["arm"]["length_mm"] == [0.0, 300.0]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--forearm", "--arm-length", "0,100"], "--forearm"),
        (["--arm-length", "100"], "--arm-length: expected MIN,MAX"),
        (["--arm-length", "200,100"], "--arm-length: expected MIN,MAX with 0 <= MIN <= MAX"),
        (["--background", "1.5"], "--background: expected a number in [0, 1]"),
        (["--sensor", "kinect"], "--sensor: invalid choice"),
        (["--shape", "global"], "--shape: invalid choice"),
        (["--realistic", "--alternatives", "2"], "--alternatives needs the plain scene"),
        (["--arm-max-hidden", "0.3"], "--arm-max-hidden limits the forearm"),
        (["--realistic", "--arm-max-hidden", "2"], "--arm-max-hidden: expected a number in [0, 1]"),
    ],
)
def test_cli_synth_bad_options_exit_2_naming_the_option(tmp_path, capsys, extra, message):
    argv = ["data", "synth", "--frames", "2", "--quiet", "--out", str(tmp_path / "x"), *extra]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
