import json

import numpy as np
import pytest

from handsearch.cli import main
from handsearch.data.alternatives import (
    LABEL_TOLERANCE,
    _FingerRenderer,
    _reach_window,
    changed_pixels,
    occluded_chains,
    resampled_parameters,
    sample_alternatives,
)
from handsearch.data.frame import Frame
from handsearch.data.shards import ShardDataset, ShardError, read_shard, write_shard
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand.kinematics import forward_kinematics, sample_articulations
from handsearch.hand.skeleton import FINGERS, PARENTS, finger_of
from handsearch.render import render_poses, visibility_from_parts

K = 10


@pytest.fixture(scope="module")
def ego_frames():
    return list(generate_frames(10, SyntheticConfig(view="ego", alternatives=K), seed=21))


def moved_joints(frame, alt):
    return np.flatnonzero(np.any(alt != frame.joints, axis=1))


def test_alternatives_render_to_the_same_part_labels(ego_frames):
    checked = 0
    for frame in ego_frames:
        if not len(frame.alt_joints):
            continue
        depth0, parts0 = render_poses(frame.joints[None], frame.camera, frame.shape)
        depth, parts = render_poses(frame.alt_joints, frame.camera, frame.shape)
        both = (depth > 0) & (depth0 > 0)
        changed = (parts != parts0) | (both & (np.abs(depth - depth0) > 1.0))
        allowed = np.floor(LABEL_TOLERANCE * (parts0 >= 0).sum())
        assert np.all(changed.sum(axis=(1, 2)) <= allowed)
        # and the frame's visibility labels hold for every alternative
        seen = np.where(frame.depth > 0, parts, -1)
        depths = np.broadcast_to(frame.depth, seen.shape)
        visible = visibility_from_parts(seen, depths, frame.camera, frame.shape)
        assert np.all(visible == frame.visible)
        checked += len(frame.alt_joints)
    assert checked >= 20


def test_alternatives_differ_only_at_occluded_joints_of_one_finger(ego_frames):
    for frame in ego_frames:
        for alt in frame.alt_joints:
            moved = moved_joints(frame, alt)
            assert moved.size > 0 and not frame.visible[moved].any()
            assert len({finger_of(int(j)) for j in moved}) == 1
            # a kinematic pose: the bones keep their lengths
            for j in moved:
                length = np.linalg.norm(alt[j] - alt[PARENTS[j]])
                expected = np.linalg.norm(frame.joints[j] - frame.joints[PARENTS[j]])
                assert length == pytest.approx(expected, abs=1e-2)


def test_some_occluded_fingers_get_ten_alternatives(ego_frames):
    best = 0
    for frame in ego_frames:
        fingers = [finger_of(int(moved_joints(frame, a)[0])) for a in frame.alt_joints]
        counts = np.bincount(fingers, minlength=5) if fingers else np.zeros(5, int)
        assert counts.max() <= K
        assert {f for f, c in enumerate(counts) if c} <= {
            f for f, _ in occluded_chains(frame.visible)
        }
        best = max(best, (counts >= K).sum())
    assert sum(len(occluded_chains(f.visible)) > 0 for f in ego_frames) >= 5
    assert best >= 1


def test_frames_are_unchanged_and_deterministic(ego_frames):
    plain = list(generate_frames(3, SyntheticConfig(view="ego"), seed=21))
    again = list(generate_frames(3, SyntheticConfig(view="ego", alternatives=K), seed=21))
    for a, b, c in zip(plain, ego_frames, again):
        assert a.alt_joints is None
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.parts, b.parts)
        np.testing.assert_array_equal(b.alt_joints, c.alt_joints)


def test_occluded_chains_follow_chapter_3_3():
    visible = np.ones(21, bool)
    assert occluded_chains(visible) == []
    visible[[9, 10, 11]] = False  # index PIP, DIP, TIP
    visible[[13, 14]] = False  # middle DIP, TIP
    visible[20] = False  # pinky TIP
    visible[6] = False  # thumb PIP alone: its tip is seen, nothing to re-sample
    assert occluded_chains(visible) == [(1, 0), (2, 1), (4, 2)]
    assert list(resampled_parameters(1, 0)) == [10, 11, 12, 13]
    assert list(resampled_parameters(2, 1)) == [16, 17]
    assert list(resampled_parameters(4, 2)) == [25]


def test_window_renderer_matches_the_full_rendering(ego_frames):
    rng = np.random.default_rng(0)
    for frame in ego_frames[:4]:
        depth0, parts0 = render_poses(frame.joints[None], frame.camera, frame.shape)
        for finger, level in occluded_chains(frame.visible):
            moved = list(FINGERS[finger][1 + level :])
            rows, cols, window = _reach_window(frame.joints, frame, finger, level)
            render = _FingerRenderer(frame.joints, frame, moved, False, window)
            params = np.repeat(frame.params[None].astype(float), 16, axis=0)
            dof = resampled_parameters(finger, level)
            params[:, dof] = sample_articulations(16, rng)[:, dof - 6]
            poses = np.repeat(frame.joints[None], 16, axis=0)
            poses[:, moved] = forward_kinematics(params, frame.shape)[:, moved]
            full_depth, full_parts = render_poses(poses, frame.camera, frame.shape)
            _, depth, parts = render(poses)
            np.testing.assert_array_equal(
                changed_pixels(depth, parts, depth0[0][rows, cols], parts0[0][rows, cols]),
                changed_pixels(full_depth, full_parts, depth0[0], parts0[0]),
            )


def test_sampler_needs_a_synthetic_frame(third_frames):
    real = Frame(depth=third_frames[0].depth, camera=third_frames[0].camera)
    with pytest.raises(ValueError, match="joints"):
        sample_alternatives(real, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match=">= 0"):
        sample_alternatives(third_frames[0], -1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="alternatives"):
        SyntheticConfig(view="ego", alternatives=-2)


def test_frame_rejects_bad_alt_joints(third_frames):
    frame = third_frames[0]
    kwargs = dict(depth=frame.depth, camera=frame.camera, joints=frame.joints)
    for bad in (np.zeros((21, 3)), np.zeros((2, 20, 3)), np.zeros((2, 21, 2))):
        with pytest.raises(ValueError, match=r"alt_joints must have shape \(A, 21, 3\)"):
            Frame(**kwargs, alt_joints=bad)
    nan = np.zeros((2, 21, 3))
    nan[1, 4, 2] = np.nan
    with pytest.raises(ValueError, match="alt_joints contain NaN"):
        Frame(**kwargs, alt_joints=nan)
    ok = Frame(**kwargs, alt_joints=np.zeros((0, 21, 3)))
    assert ok.alt_joints.shape == (0, 21, 3) and ok.alt_joints.dtype == np.float32


def test_shards_round_trip_alternatives(tmp_path, ego_frames, third_frames):
    frames = [*ego_frames[:4], third_frames[0]]  # the last one has no alternatives computed
    path = tmp_path / "shard-00000.npz"
    write_shard(path, frames)
    back = read_shard(path)
    for a, b in zip(back, frames):
        if b.alt_joints is None:
            assert a.alt_joints is None
        else:
            np.testing.assert_array_equal(a.alt_joints, b.alt_joints)
    with np.load(path) as npz:
        assert npz["alt_count"].dtype == np.int32 and npz["alt_count"][-1] == -1


def rewrite(path, **changes):
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for key, value in changes.items():
        if value is None:
            arrays.pop(key)
        else:
            arrays[key] = value
    np.savez(path, **arrays)


def test_old_shards_without_alternatives_still_load(tmp_path, ego_frames):
    path = tmp_path / "shard-00000.npz"
    write_shard(path, ego_frames[:3])
    rewrite(path, alt_count=None, alt_joints=None)  # as written before the field existed
    frames = read_shard(path)
    assert len(frames) == 3 and all(f.alt_joints is None for f in frames)
    np.testing.assert_array_equal(frames[0].joints, ego_frames[0].joints)


def test_bad_alternatives_in_a_shard_are_named(tmp_path, ego_frames):
    path = tmp_path / "shard-00000.npz"
    write_shard(path, ego_frames[:3])
    with np.load(path) as npz:
        count, alt = npz["alt_count"], npz["alt_joints"]
    rewrite(path, alt_count=None)
    with pytest.raises(ShardError, match="'alt_joints' needs key 'alt_count'"):
        read_shard(path)
    rewrite(path, alt_count=count + np.int32(1))
    with pytest.raises(ShardError, match=r"alt_joints.*sum of 'alt_count'"):
        read_shard(path)
    bad = alt.copy()
    bad[0, 0, 0] = np.nan
    rewrite(path, alt_count=count, alt_joints=bad)
    with pytest.raises(ShardError, match="'alt_joints' contains NaN"):
        read_shard(path)


def test_cli_synth_with_alternatives(tmp_path, capsys):
    out = tmp_path / "ego"
    argv = ["data", "synth", "--frames", "4", "--view", "ego", "--seed", "21"]
    assert main([*argv, "--alternatives", "3", "--out", str(out), "--quiet"]) == 0
    assert "up to 3 alternative labels per occluded finger" in capsys.readouterr().out
    dataset = ShardDataset(out)
    assert all(f.alt_joints is not None for f in dataset)
    assert sum(len(f.alt_joints) for f in dataset) > 0
    assert dataset.info["alternatives"]["per_occluded_finger"] == 3
    assert main(["data", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames_with_alternatives"] >= 1 and info["alternatives"] >= 1
    assert main(["data", "info", str(out)]) == 0
    assert "alternative labels" in capsys.readouterr().out
    # without the flag: no alternatives, and nothing about them in the info
    plain = tmp_path / "plain"
    assert main([*argv, "--out", str(plain), "--quiet"]) == 0
    capsys.readouterr()
    assert all(f.alt_joints is None for f in ShardDataset(plain))
    assert "alternatives" not in ShardDataset(plain).info
    assert main(["data", "info", str(plain), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["alternatives"] is None
    # a different K is a different data set: resuming refuses it
    assert main([*argv, "--alternatives", "5", "--out", str(out), "--quiet"]) == 1
    assert main([*argv, "--alternatives", "-1", "--out", str(out), "--quiet"]) == 2
