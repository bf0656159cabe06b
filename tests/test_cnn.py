import json
from functools import partial

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand import LAYERS
from handsearch.regressors import Context, CropBatch
from handsearch.regressors.base import chained_mean
from handsearch.regressors.cnn import PATCH, SCALES, HierCNN, HolisticCNN
from handsearch.regressors.patch_sampler import sample_rotated_patches
from handsearch.regressors.training import TrainConfig, train_cnn
from handsearch.regressors.transforms import (
    from_patch,
    sample_multiscale,
    sample_patches,
    to_patch,
)
from handsearch.regressors.zoo import load_regressor, make_regressor
from handsearch.search.hso import HSO

torch.set_num_threads(2)


@pytest.fixture(scope="module")
def crops():
    return CropBatch.from_frames(generate_frames(24, SyntheticConfig(view="third"), seed=9))


@given(
    x=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    c=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    theta=st.floats(-np.pi, np.pi),
    b=st.floats(0.05, 1.0),
)
def test_patch_transform_round_trips(x, c, theta, b):
    x, c = torch.tensor([x], dtype=torch.float64), torch.tensor([c], dtype=torch.float64)
    th = torch.tensor([theta], dtype=torch.float64)
    back = from_patch(to_patch(x, c, th, b), c, th, b)
    np.testing.assert_allclose(back.numpy(), x.numpy(), atol=1e-9)


def test_patches_look_where_they_are_told():
    img = torch.ones(1, 1, 64, 64)
    img[0, 0, 10, 40] = -0.5  # pixel centre: u = (40.5/64)*2-1, v = (10.5/64)*2-1
    centre = torch.tensor([[40.5 / 32 - 1, 10.5 / 32 - 1]])
    patch = sample_patches(img, torch.tensor([0]), centre, torch.tensor([0.3]), 1e-4, 4)
    np.testing.assert_allclose(patch.numpy(), -0.5, atol=0.01)
    # rotated by 90°: the patch's "up" is the image's right
    img2 = torch.ones(1, 1, 64, 64)
    img2[0, 0, 32, 33:40] = -1.0  # a bar just to the right of the centre
    p = sample_patches(img2, torch.tensor([0]), torch.zeros(1, 2), torch.tensor([np.pi / 2]),
                       0.25, 16)  # fmt: skip
    column = p[0, 0, :, 8]  # the patch's vertical centre line
    assert column[:8].min() < 0 and column[8:].min() > 0  # the bar is in the upper half


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), frames=st.integers(1, 3), per=st.integers(1, 40))
def test_numba_patch_sampler_equals_grid_sample(seed, frames, per):
    rng = np.random.default_rng(seed)
    images = torch.from_numpy(rng.uniform(-1, 1, (frames, 1, 64, 64)).astype(np.float32))
    n = frames * per
    index = torch.arange(frames).repeat_interleave(per)
    centre = torch.from_numpy(rng.uniform(-1.3, 1.3, (n, 2)).astype(np.float32))
    theta = torch.from_numpy(rng.uniform(-np.pi, np.pi, n).astype(np.float32))
    b = float(rng.uniform(0.05, 0.5))
    torch_path = sample_multiscale(images, index, centre, theta, b, SCALES, PATCH).numpy()
    numba_path = sample_rotated_patches(images[:, 0].numpy(), index.numpy(), centre.numpy(),
                                        theta.numpy(), np.multiply(b, SCALES), PATCH)  # fmt: skip
    # torch builds its sampling grid in float32; the kernel in float64
    np.testing.assert_allclose(numba_path, torch_path, atol=1e-4)


@pytest.mark.parametrize("cls", [HolisticCNN, HierCNN, partial(HierCNN, norm=True)])
def test_tiny_network_error_falls_and_proposals_have_the_right_shape(cls, crops):
    model = cls(width=4, seed=0)
    train = crops.subset(range(16))
    cfg = TrainConfig(epochs=12, batch_size=8, lr=3e-3, patience=20, rotate_deg=0, translate=0,
                      scale=(1.0, 1.0), lr_schedule="constant")  # fmt: skip
    log = train_cnn(model, train, val=train, config=cfg, seed=0)
    assert log.loss[-1] < 0.6 * log.loss[0]  # the training loss falls
    assert np.mean(log.val_mm[log.best_epoch]) < np.mean(log.val_mm[0])
    fixed = np.repeat(crops.joints[16:, None].astype(np.float64), 3, axis=1)
    for layer in range(4):
        p = model.propose(crops.subset(range(16, 24)), Context(layer, fixed))
        assert p.batch_shape == (8, 3) and p.dim == 3 * len(LAYERS[layer])
        assert np.all(np.isfinite(p.sample(5, 0)))


@pytest.mark.parametrize(("name", "options"),
                         [("cnn", {}), ("cnn-holistic", {}), ("cnn", {"norm": True})])  # fmt: skip
def test_a_loaded_model_is_exactly_its_file(name, options, crops, tmp_path):
    model = make_regressor(name, width=4, **options)
    train_cnn(model, crops.subset(range(12)), val=crops.subset(range(12, 16)),
              config=TrainConfig(epochs=1, batch_size=6), seed=1)  # fmt: skip
    model.save(tmp_path / "m.pt")
    loaded = load_regressor(name, tmp_path / "m.pt")
    assert getattr(loaded, "norm", False) == options.get("norm", False)
    loaded.save(tmp_path / "again.pt")
    again = load_regressor(name, tmp_path / "again.pt")
    test = crops.subset(range(16, 24))
    fixed = np.repeat(test.joints[:, None].astype(np.float64), 2, axis=1)
    for layer in range(4):
        a, b = (
            loaded.propose(test, Context(layer, fixed)),
            again.propose(test, Context(layer, fixed)),
        )
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.sample(4, 3), b.sample(4, 3))
        # the model in hand keeps float32 weights: within float16 rounding of its file
        live = model.propose(test, Context(layer, fixed))
        np.testing.assert_allclose(live.mean, a.mean, atol=2e-3)


def test_bad_model_files(crops, tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="not a readable handsearch CNN file"):
        HierCNN.load(junk)
    model = HolisticCNN(width=4)
    train_cnn(model, crops.subset(range(8)), val=crops.subset(range(8, 10)),
              config=TrainConfig(epochs=1), seed=0)  # fmt: skip
    path = tmp_path / "holi.pt"
    model.save(path)
    with pytest.raises(ValueError, match="holds a 'cnn-holistic' model, not 'cnn'"):
        HierCNN.load(path)
    blob = torch.load(path, weights_only=True)
    blob["meta"]["width"] = 8
    torch.save(blob, path)
    with pytest.raises(ValueError, match="weights do not fit"):
        HolisticCNN.load(path)
    with pytest.raises(ValueError, match="known regressors"):
        make_regressor("svm")
    with pytest.raises(FileNotFoundError, match="check the path"):
        load_regressor("cnn", tmp_path / "absent.pt")


def test_the_chained_mean_conditions_each_layer_on_the_earlier_means(crops):
    torch.manual_seed(0)
    model = HierCNN(width=4)
    model.net_, model.std_ = model._build().eval(), np.full((21, 3), 0.05)
    test = crops.subset(range(4))
    pose = chained_mean(model, test)
    np.testing.assert_array_equal(model.predict(test), pose)
    noise = np.random.default_rng(0).normal(0, 0.5, pose.shape)
    for layer in range(1, 4):
        # the layer given the chain's earlier means; the later layers play no part
        done = [j for ids in LAYERS[:layer] for j in ids]
        fixed = noise.copy()
        fixed[:, done] = pose[:, done]
        mean = model.propose(test, Context(layer, fixed[:, None])).mean
        np.testing.assert_array_equal(mean.reshape(4, -1, 3), pose[:, list(LAYERS[layer])])
        # and not the truth: conditioning on other earlier joints changes the proposal
        truth = model.propose(test, Context(layer, test.joints[:, None].astype(np.float64))).mean
        assert not np.allclose(truth.reshape(4, -1, 3), pose[:, list(LAYERS[layer])])
    # HSO's deterministic mode is the chained mean
    frames = list(generate_frames(3, SyntheticConfig(view="third"), seed=9))
    batch = CropBatch.from_frames(frames)
    estimates = HSO(model, optimizer=None, center="depth", crop_scale="fixed").estimate(frames, 0)
    np.testing.assert_array_equal(np.stack([e.pose for e in estimates]),
                                  batch.to_xyz(chained_mean(model, batch)))  # fmt: skip


def test_the_proposal_spread_is_robust_to_the_frames_a_model_gets_wrong():
    from handsearch.regressors.training import TrainConfig, residual_spread

    rng = np.random.default_rng(0)
    residuals = rng.normal(0.0, 0.04, (4000, 21, 3))
    np.testing.assert_allclose(residual_spread(residuals), 0.04, rtol=0.08)  # Gaussian: σ
    np.testing.assert_allclose(residual_spread(residuals, "std"), 0.04, rtol=0.08)
    residuals[:400] += rng.normal(0.0, 0.5, (400, 21, 3))  # 10 % of frames badly wrong
    assert np.all(residual_spread(residuals) < 0.06)
    assert np.all(residual_spread(residuals, "std") > 0.12)
    with pytest.raises(ValueError, match="unknown spread 'iqr'"):
        TrainConfig(spread="iqr")


def test_cli_width_norm_and_own_parents_reach_the_hiercnn_file(tmp_path, capsys):
    from handsearch.cli import main

    out = tmp_path / "w.pt"
    code = main(["train", "cnn", "--frames", "12", "--epochs", "1", "--width", "4", "--norm",
                 "--own-parents", "0.5", "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    model = load_regressor("cnn", out)
    assert (model.width, model.norm) == (4, True)
    card = json.loads(out.with_name(out.name + ".card.json").read_text())
    assert (card["options"]["width"], card["options"]["norm"]) == (4, True)
    assert card["options"]["own_parents"] == 0.5


@pytest.mark.parametrize("norm", [False, True])
@pytest.mark.parametrize("n", [5, 40, 600])
def test_numpy_patch_inference_gives_the_module_forward(norm, n):
    # patch_offsets applies the layers as functions and looks the one-hot ids up as
    # columns: the network's own output, in one pass of a few patches (torch's
    # convolutions), one of many (oneDNN) or several passes, batch norm included.
    from handsearch.regressors.cnn import _PatchNet
    from handsearch.regressors.patch_inference import from_patch_np, patch_offsets
    from handsearch.regressors.transforms import from_patch

    torch.manual_seed(n)
    net = _PatchNet(3, 5, width=4, norm=norm)
    for module in net.modules():
        if isinstance(module, torch.nn.BatchNorm2d):  # stats and affine away from 0 / 1
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.5, 0.5)
    net.eval()
    patches, ids = torch.randn(n, 3, PATCH, PATCH), torch.randint(0, 5, (n,))
    with torch.no_grad():
        expected = net(patches, ids)
    got = patch_offsets(net, patches.numpy(), ids.numpy())
    assert got.shape == (n, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected.numpy(), rtol=1e-5, atol=1e-5)
    center, theta = torch.rand(n, 3, dtype=torch.float64), torch.rand(n, dtype=torch.float64) * 6
    np.testing.assert_allclose(from_patch_np(got, center.numpy(), theta.numpy(), 0.2),
                               from_patch(torch.from_numpy(got).double(), center, theta, 0.2),
                               atol=1e-12)  # fmt: skip


def test_inference_in_small_batches_and_chunks_gives_the_one_pass_result(monkeypatch):
    # Few patches go through torch's own convolutions, many through oneDNN in passes of
    # INFERENCE_CHUNK: the same network output either way, and the flag is restored.
    import handsearch.regressors.cnn as cnn
    import handsearch.regressors.patch_inference as patch_inference

    torch.manual_seed(0)
    net = cnn._PatchNet(3, 5, width=4).eval()
    patches, ids = torch.randn(40, 3, PATCH, PATCH), torch.arange(40) % 5
    before = torch.backends.mkldnn.is_available() and torch._C._get_mkldnn_enabled()
    with torch.no_grad():
        whole = net(patches, ids)  # 40 > SMALL_BATCH: oneDNN
        small = torch.cat([net(patches[i : i + 5], ids[i : i + 5]) for i in range(0, 40, 5)])
    assert torch._C._get_mkldnn_enabled() == before
    torch.testing.assert_close(small, whole, rtol=1e-5, atol=1e-5)
    hier = cnn.HierNet((0.3, 0.2, 0.2), 0.15, width=4).eval()
    x = torch.randn(2, 1, 64, 64)
    n = 130  # 650 finger patches: two passes at a chunk of 512, one at a larger chunk
    index = torch.arange(2).repeat_interleave(65).repeat_interleave(5)
    args = (index, torch.rand(n * 5, 3) - 0.5, torch.zeros(n * 5), torch.arange(5).repeat(n), 1)
    with torch.no_grad():
        chunked = hier.finger_forward(x, *args)
        monkeypatch.setattr(patch_inference, "INFERENCE_CHUNK", 10_000)
        one_pass = hier.finger_forward(x, *args)
    torch.testing.assert_close(chunked, one_pass, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_own_parents_train_whole_finger_chains_from_the_networks_estimates(fraction, crops):
    # Each finger layer's parent is the truth plus noise, or, for a fraction of the fingers
    # (the same ones at every layer), what the network itself put there: the refined
    # palm's MCP for layer 1, the layer before's output for layers 2 and 3.
    from handsearch.hand import FINGERS
    from handsearch.regressors.training import _finger_loss

    model = HierCNN(width=4, seed=0)
    model.b = (0.2, 0.2, 0.2)
    net = model._build()
    x = torch.from_numpy(crops.images[:8, None].astype(np.float32))
    joints = torch.from_numpy(crops.joints[:8].astype(np.float32))
    _, palm = net.palm_forward(x)
    calls = []
    forward = net.finger_forward

    def recording(x, index, parent, theta, finger, layer):
        out = forward(x, index, parent, theta, finger, layer)
        calls.append((parent.detach().clone(), out.detach().clone()))
        return out

    net.finger_forward = recording
    cfg = TrainConfig(parent_noise=0.01, own_parents=fraction)
    loss = _finger_loss(net, x, joints, cfg, torch.Generator().manual_seed(0), palm.detach())
    assert torch.isfinite(loss)
    own = [palm.detach()[:, [c[0] for c in FINGERS]].reshape(-1, 3), calls[0][1], calls[1][1]]
    mine = []
    for layer, (parent, _) in enumerate(calls, start=1):
        truth = joints[:, [c[layer - 1] for c in FINGERS]].reshape(-1, 3)
        is_own = torch.all(parent == own[layer - 1], dim=1)
        near_truth = torch.all(torch.abs(parent - truth) < 0.06, dim=1)  # 6 σ of noise
        assert torch.all(is_own | near_truth)
        mine.append(is_own)
    assert torch.equal(mine[0], mine[1]) and torch.equal(mine[1], mine[2])  # whole chains
    share = mine[0].float().mean().item()
    assert share == fraction if fraction in (0.0, 1.0) else 0.25 < share < 0.75
    with pytest.raises(ValueError, match="own_parents is a fraction"):
        TrainConfig(own_parents=1.5)


def test_finger_forward_without_grad_gives_the_differentiable_path():
    # Inference (NumPy patches and network) and training (grid_sample, modules) give the
    # same children, also for parents that carry a gradient (a caller inside no_grad).
    from handsearch.regressors.cnn import HierNet

    torch.manual_seed(1)
    net = HierNet((0.3, 0.2, 0.2), 0.15, width=4).eval()
    x = torch.randn(2, 1, 64, 64)
    parent = (torch.rand(20, 3) - 0.5).requires_grad_()
    args = (torch.arange(2).repeat_interleave(10), parent, torch.rand(20) * 6 - 3,
            torch.arange(5).repeat(4), 2)  # fmt: skip
    with torch.no_grad():
        inferred = net.finger_forward(x, *args)
    trained = net.finger_forward(x, *args)
    assert trained.requires_grad and not inferred.requires_grad
    torch.testing.assert_close(inferred, trained.detach(), rtol=1e-5, atol=1e-5)
