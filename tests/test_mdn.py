"""SGN, MDN and HMDN (Chapter 6): densities, losses, training, proposals, model files."""

import io

import numpy as np
import pytest
import torch
from scipy.special import expit, softmax
from scipy.stats import multivariate_normal

from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.hand import LAYERS
from handsearch.regressors import Context, Gaussian, GaussianMixture, Independent
from handsearch.regressors.mdn import HMDN, MDN, SGN, SIGMA_MAX, SIGMA_MIN, DensityNet
from handsearch.regressors.mdn_losses import hmdn_nll, mixture_nll, sgn_nll
from handsearch.regressors.mdn_training import (
    MDNTrainConfig,
    crops_and_visibility,
    train_mdn,
    validation_nll,
)
from handsearch.regressors.occlusion_proposal import OcclusionProposal

torch.set_num_threads(1)

TINY = {"width": 4, "hidden": 32}
CLASSES = [SGN, MDN, HMDN]


def tiny(cls, **kw):
    return cls(**TINY, **({} if cls is SGN else {"components": 3}), **kw)


@pytest.fixture(scope="module")
def ego():
    """Six egocentric frames (about a quarter of their finger joints occluded)."""
    return crops_and_visibility(generate_frames(6, SyntheticConfig(view="ego"), seed=4))


def untrained(cls, seed=0):
    model = tiny(cls, seed=seed)
    torch.manual_seed(seed)
    model.net_ = model._build().eval()
    return model


def small_proposal(rng, batch=(), k=1, c=3):
    return OcclusionProposal(
        rng.uniform(0.1, 0.9, (*batch, k)),
        rng.normal(0, 0.5, (*batch, k, 3)),
        rng.uniform(0.2, 0.4, (*batch, k)),
        rng.uniform(0.1, 1.0, (*batch, k, c)),
        rng.normal(0, 0.8, (*batch, k, c, 3)),
        rng.uniform(0.2, 0.4, (*batch, k, c)),
    )


# --- the occlusion proposal ----------------------------------------------------------
def test_occlusion_density_integrates_to_one_on_a_grid():
    p = small_proposal(np.random.default_rng(1))
    h = 0.08
    axis = np.arange(-3.5, 3.5, h) + h / 2
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    total = np.exp(p.log_prob(grid)).sum() * h**3
    assert total == pytest.approx(1.0, abs=2e-3)


def test_occlusion_log_prob_is_the_two_level_mixture():
    rng = np.random.default_rng(2)
    p = small_proposal(rng, batch=(2,), k=2, c=3)
    x = rng.normal(0, 1, (2, 5, 6))
    expected = np.zeros((2, 5))
    for b in range(2):
        for k in range(2):
            y = x[b, :, 3 * k : 3 * k + 3]
            vis = multivariate_normal(p.visible_mean[b, k], np.diag(p.visible_std[b, k] ** 2))
            dens = p.visibility[b, k] * vis.pdf(y)
            for c in range(3):
                comp = multivariate_normal(p.means[b, k, c], np.diag(p.stds[b, k, c] ** 2))
                dens = dens + (1 - p.visibility[b, k]) * p.weights[b, k, c] * comp.pdf(y)
            expected[b] += np.log(dens)
    np.testing.assert_allclose(p.log_prob(x), expected, rtol=1e-10)
    np.testing.assert_allclose(p[1].log_prob(x[1]), expected[1], rtol=1e-10)
    occluded = np.einsum("bkc,bkcd->bkd", p.weights, p.means)
    w = p.visibility[..., None]
    np.testing.assert_allclose(p.mean, (w * p.visible_mean + (1 - w) * occluded).reshape(2, 6))


def test_sampling_by_visibility_follows_w():
    w = np.array([[0.1], [0.5], [0.9]])
    far = np.full((3, 1, 2, 3), 10.0)  # the occluded mixture far from the visible Gaussian
    far[:, :, 1] = -10.0
    weights = np.array([[[0.25, 0.75]]] * 3)
    p = OcclusionProposal(w, np.zeros((3, 1, 3)), np.full((3, 1), 0.1), weights, far,
                          np.full((3, 1, 2), 0.1))  # fmt: skip
    m = 20000
    x, v = p.sample_with_visibility(m, np.random.default_rng(3))
    assert x.shape == (3, m, 3) and v.shape == (3, m, 1)
    se = np.sqrt(w * (1 - w) / m)
    np.testing.assert_array_less(np.abs(v.mean(axis=1) - w), 4 * se)
    # each sample comes from the branch its flag says, and the components by their weights
    assert np.all(np.abs(x[v[..., 0]]).max(axis=-1) < 1)
    occ = x[~v[..., 0]]
    assert np.all(np.abs(occ).min(axis=-1) > 9)
    assert (occ[:, 0] < 0).mean() == pytest.approx(0.75, abs=0.02)
    np.testing.assert_array_equal(p.sample(7, 5), p.sample_with_visibility(7, 5)[0])


def test_occlusion_proposal_rejects_bad_parameters():
    ok = dict(visibility=np.full(2, 0.5), mean=np.zeros((2, 3)), std=np.ones(2),
              weights=np.ones((2, 4)), means=np.zeros((2, 4, 3)), stds=np.ones((2, 4)))  # fmt: skip
    assert OcclusionProposal(**ok).dim == 6
    for key, value, message in [
        ("visibility", np.full(2, 1.5), "in \\[0, 1\\]"),
        ("visibility", np.full(3, 0.5), "visibility must have shape"),
        ("std", -np.ones(2), "finite and positive"),
        ("weights", np.zeros((2, 4)), "not all be zero"),
        ("means", np.zeros((2, 4, 2)), "occluded means must have shape"),
        ("mean", np.full((2, 3), np.nan), "finite"),
    ]:
        with pytest.raises(ValueError, match=message):
            OcclusionProposal(**{**ok, key: value})


# --- activations and losses ----------------------------------------------------------
def naive_mixture(y, weights, means, stds):
    return sum(w * multivariate_normal(m, np.eye(3) * s**2).pdf(y)
               for w, m, s in zip(weights, means, stds))  # fmt: skip


@pytest.mark.parametrize("kind", ["sgn", "mdn", "hmdn-hard", "hmdn-soft"])
def test_losses_equal_a_direct_computation(kind):
    rng = np.random.default_rng(5)
    b, j, c = 2, 3, 2
    y = rng.normal(0, 0.5, (b, j, 3))
    mu, log_s = rng.normal(0, 0.5, (b, j, 3)), rng.normal(-1, 0.3, (b, j))
    logits, eps = rng.normal(0, 2, (b, j, c)), rng.normal(0, 0.5, (b, j, c, 3))
    log_sc = rng.normal(-1, 0.3, (b, j, c))
    vis_logit, v = rng.normal(0, 2, (b, j)), rng.random((b, j)) < 0.5
    t = torch.from_numpy
    log_pi = torch.log_softmax(t(logits), -1)
    pi, w = softmax(logits, -1), expit(vis_logit)
    expected = np.zeros((b, j))
    for i in range(b):
        for k in range(j):
            single = multivariate_normal(mu[i, k], np.eye(3) * np.exp(log_s[i, k]) ** 2).pdf(
                y[i, k]
            )
            multi = naive_mixture(y[i, k], pi[i, k], eps[i, k], np.exp(log_sc[i, k]))
            if kind == "sgn":
                expected[i, k] = -np.log(single)
            elif kind == "mdn":
                expected[i, k] = -np.log(multi)
            else:
                ww = float(v[i, k]) if kind == "hmdn-hard" else w[i, k]
                bce = -(v[i, k] * np.log(w[i, k]) + (1 - v[i, k]) * np.log(1 - w[i, k]))
                expected[i, k] = bce - ww * np.log(single) - (1 - ww) * np.log(multi)
    if kind == "sgn":
        got = sgn_nll(t(mu), t(log_s), t(y))
    elif kind == "mdn":
        got = mixture_nll(log_pi, t(eps), t(log_sc), t(y))
    else:
        got = hmdn_nll(t(vis_logit), t(mu), t(log_s), log_pi, t(eps), t(log_sc), t(y), t(v),
                       kind.removeprefix("hmdn-"))  # fmt: skip
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-9)


def test_soft_loss_learns_w_from_the_labels_only():
    """The soft weights are visibility *samples* in expectation: no gradient through them."""
    rng = np.random.default_rng(6)
    logit = torch.tensor(rng.normal(0, 1, (1, 4)), requires_grad=True)
    visible_gaussian = (rng.normal(0, 0.5, (1, 4, 3)), rng.normal(-2, 0.1, (1, 4)))
    mixture = (np.log(np.full((1, 4, 2), 0.5)), rng.normal(0, 0.5, (1, 4, 2, 3)),
               rng.normal(-2, 0.1, (1, 4, 2)))  # fmt: skip
    target = rng.normal(0, 0.5, (1, 4, 3))
    args = [torch.from_numpy(a) for a in (*visible_gaussian, *mixture, target)]
    v = torch.tensor([[True, False, True, False]])
    hmdn_nll(logit, *args, v, "soft").sum().backward()
    np.testing.assert_allclose(logit.grad.numpy(), expit(logit.detach().numpy()) - v.numpy())


@pytest.mark.parametrize("kind", ["sgn", "mdn", "hmdn"])
@pytest.mark.parametrize("scale", [1e4, 1e30])
def test_activations_and_losses_stay_finite_for_extreme_inputs(kind, scale):
    net = DensityNet(kind, 3, width=2, hidden=8)
    gen = torch.Generator().manual_seed(0)
    raw = (torch.randn(4, 21, net.per_joint, generator=gen) * scale).requires_grad_()
    params = net.decode(raw)
    for name in params._fields:
        if "log_std" in name:
            sigma = getattr(params, name).exp()
            assert torch.all(sigma >= SIGMA_MIN * 0.999) and torch.all(sigma <= SIGMA_MAX * 1.001)
        if name == "log_weights":
            np.testing.assert_allclose(params.log_weights.exp().sum(-1).detach(), 1, rtol=1e-5)
    from handsearch.regressors.mdn import density_loss

    target = torch.randn(4, 21, 3, generator=gen) * 1e4  # far from everything
    visible = torch.rand(4, 21, generator=gen) < 0.5
    for mode in ("soft", "hard"):
        loss = density_loss(params, target, visible, mode).mean()
        grad = torch.autograd.grad(loss, raw, retain_graph=True)[0]
        assert torch.isfinite(loss) and torch.all(torch.isfinite(grad))


def test_hmdn_output_has_the_size_of_an_mdn_with_one_more_component():
    for c in (10, 20, 30):
        assert DensityNet("hmdn", c).per_joint == DensityNet("mdn", c).per_joint == 5 * (c + 1)
    assert DensityNet("sgn").per_joint == 4


# --- regressors ----------------------------------------------------------------------
@pytest.mark.parametrize("cls", CLASSES)
def test_proposals_have_layer_shape_and_are_normalised(cls, ego):
    batch, _ = ego
    model = untrained(cls)
    fixed = np.zeros((len(batch), 4, 21, 3))
    for layer in range(4):
        p = model.propose(batch, Context(layer, fixed))
        assert p.batch_shape == (len(batch), 4) and p.dim == 3 * len(LAYERS[layer])
        np.testing.assert_array_equal(p.mean[:, 0], p.mean[:, 3])  # holistic: same per chain
        x = p.sample(5, 0)
        assert x.shape == (len(batch), 4, 5, p.dim) and np.all(np.isfinite(p.log_prob(x)))
    np.testing.assert_allclose(
        model.predict(batch)[:, list(LAYERS[2])].reshape(len(batch), -1),
        model.propose(batch, Context(2)).mean[:, 0],
    )
    # E_p[q/p] = ∫q = 1 for any density q: p is normalised (q/p bounded, so MC is exact enough)
    one = batch.subset([0])
    for joint in (0, 8, 20):
        p = model.joint_proposal(one, [joint])
        q = dominated(p.parts[0] if isinstance(p, Independent) else p)
        x = p.sample(40000, 7)
        assert np.exp(q.log_prob(x) - p.log_prob(x)).mean() == pytest.approx(1.0, abs=0.03)


def dominated(p):
    """A Gaussian q with q/p bounded: half of p, its heaviest component, its visible branch."""
    if isinstance(p, Gaussian):
        return Gaussian(p.mean, p.std / 2)  # q/p <= 8
    if isinstance(p, GaussianMixture):
        c = int(np.argmax(p.weights[0]))
        return Gaussian(p.means[:, c], p.stds[:, c])  # q/p <= 1/π_c
    return Gaussian(p.visible_mean[:, 0], p.visible_std[:, 0])  # q/p <= 1/w


@pytest.mark.parametrize("cls", CLASSES)
def test_a_tiny_model_overfits_a_few_frames(cls, ego):
    batch, visible = ego
    model = tiny(cls, seed=0)
    cfg = MDNTrainConfig(epochs=40, batch_size=6, lr=3e-3, patience=100, rotate_deg=0,
                         translate=0, scale=(1.0, 1.0))  # fmt: skip
    log = train_mdn(model, batch, visible=visible, val=batch, val_visible=visible, config=cfg)
    assert np.all(np.isfinite(log.loss))
    assert log.loss[-1] < log.loss[0] - 2.0  # nats per joint
    assert log.val_nll[log.best_epoch] == min(log.val_nll)
    assert np.mean(log.val_mm[-1]) < 0.7 * np.mean(log.val_mm[0])
    best = validation_nll(model, batch, visible if cls is HMDN else None)  # the kept weights
    assert best == pytest.approx(min(log.val_nll), rel=1e-6)


def test_errors_and_options(ego):
    batch, visible = ego
    with pytest.raises(ValueError, match="needs visibility labels"):
        train_mdn(tiny(HMDN), batch)
    with pytest.raises(ValueError, match="must have shape \\(6, 21\\)"):
        train_mdn(tiny(HMDN), batch, visible=visible[:3])
    with pytest.raises(ValueError, match="not trained"):
        tiny(MDN).propose(batch, Context(0))
    with pytest.raises(ValueError, match="HMDN loss must be one of"):
        HMDN(loss="medium")
    model = untrained(HMDN)
    model.routing = "threshold"
    w = model.joint_proposal(batch, range(21)).visibility
    assert set(np.unique(w)) <= {0.0, 1.0}
    model.routing = "maybe"
    with pytest.raises(ValueError, match="routing must be"):
        model.propose(batch, Context(0))
    frames = list(generate_frames(1, SyntheticConfig(view="ego"), seed=4))
    frames[0].visible = None
    with pytest.raises(ValueError, match="no visibility labels"):
        crops_and_visibility(frames)


# --- model files ---------------------------------------------------------------------
@pytest.mark.parametrize("cls", CLASSES)
def test_a_loaded_model_is_exactly_its_file(cls, ego, tmp_path):
    batch, _ = ego
    model = untrained(cls, seed=3)
    if cls is HMDN:
        model.loss = "hard"
    path = tmp_path / f"{cls.name}.pt"
    model.save(path)
    loaded = cls.load(path)
    assert loaded.get_params() == model.get_params()
    loaded.save(tmp_path / "again.pt")
    back = cls.load(tmp_path / "again.pt")
    context = Context(3, np.zeros((len(batch), 2, 21, 3)))
    a, b = loaded.propose(batch, context), back.propose(batch, context)
    # the model in hand keeps float32 weights: within float16 rounding of its file
    np.testing.assert_allclose(model.propose(batch, context).mean, a.mean, atol=2e-3)
    np.testing.assert_array_equal(a.sample(9, 1), b.sample(9, 1))
    np.testing.assert_array_equal(a.mean, b.mean)
    x = a.sample(3, 2)
    np.testing.assert_array_equal(a.log_prob(x), b.log_prob(x))


def test_bad_model_files_say_what_is_wrong(ego, tmp_path):
    model = untrained(MDN)
    good = tmp_path / "mdn.pt"
    model.save(good)
    with pytest.raises(ValueError, match="holds a 'mdn' model, not 'hmdn'"):
        HMDN.load(good)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a model at all")
    with pytest.raises(ValueError, match=r"garbage\.pt: not a readable handsearch mdn file"):
        MDN.load(garbage)
    blob = torch.load(good, weights_only=True)

    def write(name, obj):
        buffer = io.BytesIO()
        torch.save(obj, buffer)
        (tmp_path / name).write_bytes(buffer.getvalue())
        return tmp_path / name

    for name, obj, message in [
        ("list.pt", [1, 2], "not a handsearch mdn file"),
        ("cnn.pt", {**blob, "meta": {**blob["meta"], "format": "handsearch-cnn"}},
         "not a handsearch mdn file"),
        ("v2.pt", {**blob, "meta": {**blob["meta"], "version": 2}}, "mdn format version 2"),
        ("c7.pt", {**blob, "meta": {**blob["meta"], "components": 7}}, "weights do not fit"),
        ("w0.pt", {**blob, "meta": {**blob["meta"], "width": 0}}, "bad mdn options"),
        ("nostate.pt", {"meta": blob["meta"]}, "no weights"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=message):
            MDN.load(write(name, obj))
    hmdn = untrained(HMDN)
    hmdn.save(tmp_path / "h.pt")
    blob = torch.load(tmp_path / "h.pt", weights_only=True)
    with pytest.raises(ValueError, match="HMDN loss must be one of"):
        HMDN.load(write("h2.pt", {**blob, "meta": {**blob["meta"], "loss": "nope"}}))


@pytest.mark.parametrize("name", ["sgn", "hmdn"])
def test_cli_trains_a_density_model_that_loads_by_file(name, tmp_path, capsys):
    from handsearch.cli import main

    out = tmp_path / f"{name}.pt"
    extra = ["--components", "3", "--loss", "hard"] if name == "hmdn" else []
    code = main(["train", name, "--frames", "12", "--epochs", "1", "--out", str(out), "--quiet",
                 *extra])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert out.is_file() and out.with_name(out.name + ".card.json").is_file()
    from handsearch.regressors.zoo import REGRESSORS

    model = REGRESSORS[name].load(out)
    if name == "hmdn":
        assert model.components == 3 and model.loss == "hard"
