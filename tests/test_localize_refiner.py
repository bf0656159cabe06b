"""The centre refiner: training, files, and the shipped model on frames with a forearm."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from handsearch.camera import Crop, estimate_hand_center
from handsearch.data.frame import Frame
from handsearch.data.sources import load_frames
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.localize import (
    DEFAULT_LOCALIZER,
    CenterRefiner,
    LocalizerConfig,
    RealisticFrames,
    RefinedCenters,
    load_localizer,
    reference_point,
    train_localizer,
)
from handsearch.localize.refiner import MIN_DEPTH_MM
from handsearch.localize.training import run_localizer_training
from handsearch.regressors.zoo import default_model_path

torch.set_num_threads(1)

shipped = pytest.mark.skipif(not DEFAULT_LOCALIZER.is_file(), reason="no shipped localizer")


@pytest.fixture(scope="module")
def small():
    """16 labelled frames with a forearm, both views (seed 21), and a refiner trained on them."""
    frames = [*generate_frames(8, SyntheticConfig(view="third", forearm=True), seed=21),
              *generate_frames(8, SyntheticConfig(view="ego", forearm=True), seed=21)]  # fmt: skip
    config = LocalizerConfig(epochs=3, batch_size=8, lr=3e-3, width=4, hidden=32)
    return frames, train_localizer(frames, config=config, seed=0)


def _one_step_error(refiner: CenterRefiner, frames: list[Frame]) -> float:
    """Mean distance (mm) from the reference point after one step from the depth estimate."""
    refs = reference_point(np.stack([f.joints for f in frames]))
    return float(np.linalg.norm(refiner.refine(frames, iterations=1) - refs, axis=1).mean())


def test_a_tiny_training_run_lowers_the_error_on_its_training_frames(small):
    frames, result = small
    held_out = {id(d) for d in result.val_depths}
    train = [f for f in frames if id(f.depth) not in held_out]
    assert len(train) == result.train_frames == 14 and result.val_frames == 2
    untrained = CenterRefiner(width=4, hidden=32)
    torch.manual_seed(result.refiner.seed)  # the network the run started from
    untrained.net_ = untrained.build().eval()
    before, after = _one_step_error(untrained, train), _one_step_error(result.refiner, train)
    assert after < 0.8 * before, (before, after)
    assert len(result.log.loss) == 3 and result.log.loss[-1] < result.log.loss[0]
    assert result.refined_errors.shape == result.depth_errors.shape == (2,)


def test_refine_takes_frames_or_depth_with_its_camera(small):
    frames, result = small
    refiner = result.refiner
    by_frames = refiner.refine(frames[:3])
    depth = np.stack([f.depth for f in frames[:3]])
    np.testing.assert_array_equal(refiner.refine(depth, frames[0].camera), by_frames)
    one = refiner.refine(frames[0].depth, frames[0].camera)
    assert one.shape == (3,)
    np.testing.assert_allclose(one, by_frames[0], atol=1e-3)  # batch of 1: other float sums
    start = np.stack([estimate_hand_center(f.depth, f.camera) for f in frames[:3]])
    np.testing.assert_array_equal(refiner.refine(frames[:3], start=start, iterations=0), start)
    # each step moves at most to the edge of the crop (half a cube)
    moved = refiner.refine(frames[:3], start=start, iterations=1)
    for s, m, f in zip(start, moved, frames[:3]):
        assert np.all(np.abs(Crop(f.camera, s).xyz_to_crop(m)) <= 1.0 + 1e-9)


def test_training_refuses_unlabelled_frames_by_name(small):
    frames, _ = small
    bare = Frame(depth=frames[1].depth, camera=frames[1].camera)
    with pytest.raises(ValueError, match="frame 1: no joint labels"):
        train_localizer([frames[0], bare], config=LocalizerConfig(epochs=1))
    with pytest.raises(ValueError, match="at least 2 labelled frames"):
        train_localizer(frames[:1], config=LocalizerConfig(epochs=1))


def test_model_file_round_trip_and_card(tmp_path):
    out = tmp_path / "loc.pt"
    config = LocalizerConfig(epochs=1, batch_size=8, width=4, hidden=16)
    card = run_localizer_training(out, frames=12, config=config, command="handsearch train ...")
    loaded = CenterRefiner.load(out)
    assert loaded.meta() == {**loaded.meta(), "format": "handsearch-localizer", "width": 4}
    assert card["command"] == "handsearch train ..." and card["file"] == "loc.pt"
    assert card["training_data"]["frames"] == 12 and "realistic(V)" in card["training_data"]["data"]
    val = card["validation_center_error"]
    assert set(val["refined"]) == {"median_mm", "p90_mm"} and val["frames"] == 1
    assert (tmp_path / "loc.pt.card.json").is_file() and card["size_bytes"] == out.stat().st_size
    frames = list(RealisticFrames(2, seed=5))
    np.testing.assert_array_equal(load_localizer(out).refine(frames), loaded.refine(frames))


def test_a_deeper_normalised_network_round_trips_through_its_file(tmp_path):
    refiner = CenterRefiner(width=4, hidden=16, blocks=2, norm=True, iterations=2)
    torch.manual_seed(0)
    refiner.net_ = refiner.build().eval()
    convs = [m for m in refiner.net_.conv if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 4 + 3  # one more per resolution after the first
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in refiner.net_.conv) == len(convs)
    refiner.save(tmp_path / "deep.pt")
    loaded = CenterRefiner.load(tmp_path / "deep.pt")
    assert (loaded.blocks, loaded.norm) == (2, True)
    frames = list(RealisticFrames(2, seed=5))
    # float16 in the file: the same centres to well under a millimetre
    np.testing.assert_allclose(loaded.refine(frames), refiner.refine(frames), atol=0.5)
    with pytest.raises(ValueError, match="blocks must be >= 1"):
        CenterRefiner(blocks=0)


def test_a_step_never_puts_the_centre_behind_the_camera():
    class TowardsTheCamera(torch.nn.Module):
        def forward(self, x):
            return torch.tensor([[0.0, 0.0, -1.0]]).repeat(len(x), 1)

    refiner = CenterRefiner(iterations=5)
    refiner.net_ = TowardsTheCamera()
    frames = list(RealisticFrames(2, seed=5))
    centers = refiner.refine(frames)  # five half-cube moves towards the camera
    assert np.all(centers[:, 2] >= MIN_DEPTH_MM)


def test_bad_model_files_are_refused_naming_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no localizer model at"):
        load_localizer(tmp_path / "missing.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(b"PK\x03\x04" + b"\x00" * 20)
    with pytest.raises(ValueError, match=rf"{truncated}: not a readable handsearch localizer"):
        CenterRefiner.load(truncated)
    cnn = default_model_path("cnn")
    if cnn.is_file():
        with pytest.raises(ValueError, match=rf"{cnn}: not a handsearch localizer file"):
            CenterRefiner.load(cnn)


def test_frames_alternate_views_and_never_share_a_stream():
    frames = RealisticFrames(4)
    assert [f.meta["view"] for f in frames] == ["third", "ego", "third", "ego"]
    assert frames[2].meta == {**frames[2].meta, "seed": 1, "index": 2}
    assert frames[2].meta["arm"] is not None  # the built-in data's realistic recipe
    assert not np.allclose(frames[0].params[6:], frames[1].params[6:])
    with pytest.raises(IndexError, match="frame 4 is out of range"):
        frames[4]


@shipped
def test_the_shipped_refiner_beats_the_depth_estimate_on_forearm_frames():
    frames = [*generate_frames(10, SyntheticConfig(view="third", forearm=True), seed=7),
              *generate_frames(10, SyntheticConfig(view="ego", forearm=True), seed=7)]  # fmt: skip
    refs = reference_point(np.stack([f.joints for f in frames]))
    depth = np.stack([estimate_hand_center(f.depth, f.camera) for f in frames])
    refined = RefinedCenters().centers(frames, range(len(frames)))
    depth_error = np.median(np.linalg.norm(depth - refs, axis=1))
    refined_error = np.median(np.linalg.norm(refined - refs, axis=1))
    assert refined_error < 0.6 * depth_error, (depth_error, refined_error)


@shipped
def test_the_shipped_refiner_finds_realistic_hands_to_a_few_millimetres():
    """The built-in test sets' first frames (forearm, sensors, backgrounds): issue 13's bar.

    Wave 1's refiner's median on these 60 frames was 8.6 mm, the first stage of the
    shipped one's 6.1 (its worst 49 mm; a refiner that walks away from the hand ends
    hundreds off), and with its fine stage 3.4 (worst 47 mm).
    """
    frames = [*load_frames("synthetic:third:test", 30), *load_frames("synthetic:ego:test", 30)]
    refs = reference_point(np.stack([f.joints for f in frames]))
    errors = np.linalg.norm(RefinedCenters().centers(frames, range(60)) - refs, axis=1)
    assert np.median(errors) < 5.0 and errors.max() < 150.0, (np.median(errors), errors.max())


def _untrained(seed: int = 0, **options) -> CenterRefiner:
    refiner = CenterRefiner(width=4, hidden=16, **options)
    torch.manual_seed(seed)
    refiner.net_ = refiner.build().eval()
    return refiner


def test_a_fine_stage_trains_on_top_of_its_base_and_both_travel_in_one_file(tmp_path):
    base = _untrained(iterations=2)
    frames = list(RealisticFrames(12, seed=5))
    config = LocalizerConfig.fine_stage(epochs=1, batch_size=8, width=4, hidden=16)
    result = train_localizer(frames, config=config, seed=0, base=base)
    cascade = result.refiner
    assert base.fine is None and cascade.fine is not None and cascade.net_ is base.net_
    assert (cascade.fine.cube_mm, cascade.fine.iterations, cascade.fine.max_shift_mm) == (
        160.0, 2, 30.0)  # fmt: skip
    first = base.refine(frames)
    both = cascade.refine(frames)
    np.testing.assert_array_equal(cascade.refine(frames, fine=False), first)
    assert np.all(np.linalg.norm(both - first, axis=1) <= 30.0 + 1e-9)  # the fine bound
    cascade.save(tmp_path / "two.pt")
    loaded = CenterRefiner.load(tmp_path / "two.pt")
    assert loaded.meta()["fine"]["cube_mm"] == 160.0 and loaded.fine.max_shift_mm == 30.0
    np.testing.assert_allclose(loaded.refine(frames), both, atol=0.5)  # float16 in the file
    with pytest.raises(ValueError, match="already has a fine stage"):
        train_localizer(frames, config=config, base=cascade)


def test_max_shift_bounds_a_stage_s_steps_together():
    class Right(torch.nn.Module):
        def forward(self, x):
            return torch.tensor([[0.5, 0.0, 0.0]]).repeat(len(x), 1)

    bounded = CenterRefiner(iterations=4, max_shift_mm=20.0)
    bounded.net_ = Right()
    free = CenterRefiner(iterations=4)
    free.net_ = Right()
    frames = list(RealisticFrames(2, seed=5))
    start = np.stack([estimate_hand_center(f.depth, f.camera) for f in frames])
    moved = np.linalg.norm(bounded.refine(frames, start=start) - start, axis=1)
    np.testing.assert_allclose(moved, 20.0)
    assert np.all(np.linalg.norm(free.refine(frames, start=start) - start, axis=1) > 100.0)
    with pytest.raises(ValueError, match="max_shift_mm must be > 0"):
        CenterRefiner(max_shift_mm=0.0)
    with pytest.raises(ValueError, match="cannot have a fine stage of its own"):
        CenterRefiner(fine=CenterRefiner(fine=CenterRefiner()))


class _RightWhereDepth(torch.nn.Module):
    """Steps right (0.1 of the half-cube) where the crop holds depth, stays where it holds none."""

    def __init__(self) -> None:
        super().__init__()
        self.batches: list[int] = []

    def forward(self, x):
        self.batches.append(len(x))
        seen = (x < 1).flatten(1).any(1).float()
        return torch.stack([0.1 * seen, 0 * seen, 0 * seen], 1)


def test_a_frame_stops_walking_once_its_step_is_below_stop_mm(tmp_path):
    from handsearch.camera import Camera

    camera = Camera(200.0, 200.0, 80.0, 60.0, 160, 120)
    depth = np.stack([np.zeros((120, 160)), np.full((120, 160), 500.0)])  # empty, a wall
    start = np.array([[0.0, 0.0, 500.0], [0.0, 0.0, 500.0]])
    for stop, batches in ((None, [2] * 5), (10.0, [2, 2, 1, 1, 1]), (20.0, [2, 2])):
        refiner = CenterRefiner(iterations=5, stop_mm=stop, min_iterations=2)
        refiner.net_ = net = _RightWhereDepth()
        moved = np.linalg.norm(refiner.refine(depth, camera, start=start) - start, axis=1)
        assert net.batches == batches, (stop, net.batches)
        assert moved[0] == 0.0 and moved[1] == pytest.approx(12.5 * len(batches))
    _untrained(stop_mm=20.0, min_iterations=2).save(tmp_path / "stop.pt")
    loaded = CenterRefiner.load(tmp_path / "stop.pt")
    assert (loaded.stop_mm, loaded.min_iterations) == (20.0, 2)
    assert loaded.meta()["stop_mm"] == 20.0
    loaded.stop_mm = None  # a file written without a stop: every frame takes every step
    loaded.save(tmp_path / "all.pt")
    assert CenterRefiner.load(tmp_path / "all.pt").stop_mm is None
    with pytest.raises(ValueError, match="stop_mm must be > 0"):
        CenterRefiner(stop_mm=0.0)
    with pytest.raises(ValueError, match="min_iterations must be >= 0"):
        CenterRefiner(min_iterations=-1)


def test_the_folded_inference_network_is_the_network_and_follows_its_weights():
    refiner = _untrained(norm=True, blocks=2)
    net = refiner.net_
    torch.manual_seed(3)
    with torch.no_grad():  # batch statistics that are not the identity
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
    images = np.random.default_rng(0).uniform(-1, 1, (5, 64, 64)).astype(np.float32)
    with torch.no_grad():
        plain = net(torch.from_numpy(images)[:, None]).numpy()
    np.testing.assert_allclose(refiner.predict_offsets(images), plain, atol=1e-5)
    folded = refiner._inference_net()
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    with torch.no_grad():
        net.head[-1].bias.add_(1.0)  # the weights change: the folded copy follows
    np.testing.assert_allclose(refiner.predict_offsets(images), plain + 1.0, atol=1e-5)
    net.train()  # a training run's epoch, then its held-out frames
    with torch.no_grad():
        net.conv[0].weight.mul_(2.0)
        expected = net.eval()(torch.from_numpy(images)[:, None]).numpy()
    net.train()
    np.testing.assert_allclose(refiner.predict_offsets(images), expected, atol=1e-5)


@shipped
def test_the_shipped_refiner_stops_most_frames_early_and_is_as_precise_as_every_step():
    """Its first stage stops a frame once a step moves it < 10 mm (after 2 of at most 6)."""
    refiner = load_localizer()
    assert (refiner.stop_mm, refiner.min_iterations, refiner.iterations) == (10.0, 2, 6)
    frames = list(load_frames("synthetic:ego:test", 40))
    refs = reference_point(np.stack([f.joints for f in frames]))
    start = np.stack([estimate_hand_center(f.depth, f.camera) for f in frames])
    every = CenterRefiner.load(DEFAULT_LOCALIZER)
    every.stop_mm = None
    calls: list[int] = []
    hook = refiner.net_.register_forward_hook(lambda m, i, o: calls.append(len(i[0])))
    try:
        early = refiner.refine(frames, start=start, fine=False)
    finally:
        hook.remove()
    assert sum(calls) < 0.6 * 6 * len(frames), calls  # steps taken, against every step
    e_early = np.linalg.norm(refiner.fine.walk(
        [f.depth for f in frames], [f.camera for f in frames], early) - refs, axis=1)  # fmt: skip
    e_every = np.linalg.norm(every.refine(frames, start=start) - refs, axis=1)
    assert np.median(e_early) < np.median(e_every) + 0.5, (np.median(e_early), np.median(e_every))


def test_a_file_whose_fine_stage_is_damaged_is_refused_naming_it(tmp_path):
    cascade = _untrained(fine=_untrained(1, cube_mm=160.0, max_shift_mm=30.0))
    cascade.save(tmp_path / "two.pt")
    blob = torch.load(tmp_path / "two.pt", weights_only=True)
    del blob["fine_state"]["head.2.weight"]
    torch.save(blob, tmp_path / "broken.pt")
    with pytest.raises(ValueError, match=r"broken.pt: weights do not fit the localizer fine stage"):
        CenterRefiner.load(tmp_path / "broken.pt")
    blob["meta"]["fine"] = "160 mm"
    torch.save(blob, tmp_path / "header.pt")
    with pytest.raises(ValueError, match=r"header.pt: localizer fine stage header is incomplete"):
        CenterRefiner.load(tmp_path / "header.pt")


def test_train_localizer_fine_of_writes_both_stages_and_the_first_stage_s_score(tmp_path, capsys):
    from handsearch.cli.main import main

    base = _untrained(iterations=1)
    base.save(tmp_path / "base.pt")
    out = tmp_path / "fine.pt"
    code = main(["train", "localizer", "--fine-of", str(tmp_path / "base.pt"), "--frames", "12",
                 "--epochs", "1", "--width", "4", "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0 and "first stage alone" in capsys.readouterr().out
    card = json.loads((tmp_path / "fine.pt.card.json").read_text())
    assert card["options"]["cube_mm"] == 160.0 and card["fine_stage_of"]["options"]["width"] == 4
    assert "default_rng([2, i])" in card["training_data"]["data"]  # not the base's frames
    assert set(card["validation_center_error"]["first_stage_only"]) == {"median_mm", "p90_mm"}
    assert CenterRefiner.load(out).fine is not None
    code = main(["train", "localizer", "--fine-of", str(out), "--frames", "12", "--out",
                 str(tmp_path / "again.pt"), "--quiet"])  # fmt: skip
    assert code == 2 and "already has a fine stage" in capsys.readouterr().err
