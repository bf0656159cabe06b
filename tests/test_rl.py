import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from handsearch.regressors.zoo import default_model_path
from handsearch.rl import encode_observations, load_policy

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip


@pytest.fixture(autouse=True)
def cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """A continuous and a pick-a-proposal policy, trained for a few hundred steps."""
    import os

    from handsearch.rl.train import train_ppo

    os.environ["HANDSEARCH_CACHE"] = str(tmp_path_factory.getbasetemp() / "cache")
    out = tmp_path_factory.mktemp("policies")
    trained = {}
    for discrete in (False, True):
        path = out / f"policy-{discrete}.pt"
        trained[discrete] = (train_ppo(path, timesteps=256, samples=8, frames=6, n_envs=1,
                                       eval_frames=4, discrete=discrete, progress=False),
                             path)  # fmt: skip
    return trained


@pytest.mark.parametrize("form", ["image", "flat"])
def test_batched_encoding_equals_the_sb3_wrapper(form):
    import gymnasium as gym

    import handsearch.envs  # noqa: F401
    from handsearch.envs.wrappers import SB3Observation

    env = gym.make("handsearch/HierarchicalPose-v0", frames=6, samples=4)
    wrapped = SB3Observation(env, form=form)
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(obs["proposals"][0])  # layer 1: some joints fixed
    expected = wrapped.observation(obs)
    got = encode_observations(obs["depth"][None], obs["pose"][None], obs["fixed"][None],
                              obs["layer"], obs["proposals"][None], form)  # fmt: skip
    if form == "flat":
        np.testing.assert_array_equal(got[0], expected)
    else:
        for key in ("depth", "state"):
            np.testing.assert_array_equal(got[key][0], expected[key])
    assert wrapped.observation_space.contains(expected)


def test_training_writes_a_policy_file_and_a_learning_curve(policies):
    for discrete, (result, path) in policies.items():
        assert path.is_file() and path.with_suffix(".curve.png").is_file()
        assert len(result.returns) >= 256 // 4 - 1  # four steps per episode
        assert np.all(np.isfinite(result.returns))
        policy = load_policy(path)
        assert policy.discrete is discrete and policy.samples == 8


def test_saved_policy_answers_exactly_as_trained(policies, tmp_path):
    result, path = policies[False]
    loaded = load_policy(path)
    rng = np.random.default_rng(0)
    obs = encode_observations(rng.uniform(-1, 1, (3, 64, 64)), rng.uniform(-1, 1, (3, 21, 3)),
                              np.zeros((3, 21)), 0, rng.uniform(-1, 1, (3, 8, 18)))  # fmt: skip
    a = result.policy.candidates(obs, 5, np.random.default_rng(1))
    b = loaded.candidates(obs, 5, np.random.default_rng(1))
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert a.shape == (3, 5, 18) and np.all(np.abs(a) <= 1)


def test_bad_policy_files_are_refused(tmp_path):
    import torch

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a policy")
    with pytest.raises(ValueError, match="not a readable handsearch policy"):
        load_policy(junk)
    other = tmp_path / "other.pt"
    torch.save({"meta": {"format": "handsearch-cnn", "version": 1}}, other)
    with pytest.raises(ValueError, match="not a handsearch policy file"):
        load_policy(other)
    wrong = tmp_path / "wrong.pt"
    meta = {"format": "handsearch-policy", "version": 1, "kind": "ppo", "form": "image",
            "samples": 8, "discrete": False}  # fmt: skip
    torch.save({"meta": meta, "state": {"bogus": torch.zeros(2)}}, wrong)
    with pytest.raises(ValueError, match="do not fit"):
        load_policy(wrong)


@pytest.mark.parametrize("discrete", [False, True])
def test_rl_optimizer_runs_inside_hso(policies, discrete):
    from handsearch.data.synthetic import SyntheticConfig, generate_frames
    from handsearch.regressors.zoo import load_regressor
    from handsearch.search import HSO

    _, path = policies[discrete]
    frames = list(generate_frames(2, SyntheticConfig(view="third"), seed=11))
    hso = HSO(load_regressor("forest"), "rl", chains=3, samples=10,
              optimizer_options={"policy": str(path)})  # fmt: skip
    assert hso.draw == 10  # the policy reads its M=8, but HSO draws at least min(30, M)
    estimates = hso.estimate(frames, rng=0)
    again = hso.estimate(frames, rng=0)
    for e, f, g in zip(estimates, frames, again):
        assert np.all(np.isfinite(e.pose)) and np.all(np.isfinite(e.silver))
        np.testing.assert_array_equal(e.pose, g.pose)
        assert np.linalg.norm(e.pose - f.joints, axis=1).mean() < 100


def test_rl_optimizer_needs_the_observation_context(policies):
    from handsearch.optimizers import BatchProblem, minimize_batch

    _, path = policies[False]
    problem = BatchProblem(energy=lambda x: (x**2).sum(-1), initial=np.zeros((2, 8, 15)),
                           scale=1.0)  # fmt: skip
    with pytest.raises(ValueError, match="context"):
        minimize_batch("rl", problem, 10, 0, policy=str(path))
    with pytest.raises(ValueError, match="no shipped policy 'nope'"):
        minimize_batch("rl", problem, 10, 0, policy="nope")


def test_example_compares_rl_with_naive_and_pso(policies):
    import subprocess
    import sys
    from pathlib import Path

    _, path = policies[False]
    script = Path(__file__).parents[1] / "examples" / "train_rl_policy.py"
    out = subprocess.run([sys.executable, str(script), "--policy", str(path), "--frames", "4",
                          "--chains", "2", "--budget", "8"], capture_output=True, text=True,
                         timeout=300, check=True).stdout  # fmt: skip
    rows = {line.split()[0]: [float(x) for x in line.split()[1:]] for line in out.splitlines()
            if line.split()[:1] and line.split()[0] in ("naive", "pso", "rl")}  # fmt: skip
    assert set(rows) == {"naive", "pso", "rl"}
    assert all(len(v) == 2 and np.all(np.isfinite(v)) and v[0] > 0 for v in rows.values())


def test_the_native_vec_env_adapter_resets_finished_copies_in_the_same_step():
    import gymnasium as gym

    import handsearch.envs  # noqa: F401
    from handsearch.rl.vec_env import NativeVecEnv

    envs = gym.make_vec("handsearch/HierarchicalPose-v0", num_envs=3, frames=6, samples=4)
    venv = NativeVecEnv(envs, form="flat", spread=True)
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (3, 64 * 64 + 88 + 4 * 18 + 36) and venv.observation_space.contains(obs[0])
    for step in range(4):
        actions = np.zeros((3, 18), dtype=np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        assert rewards.shape == (3,) and np.all(np.isfinite(rewards))
        assert dones.all() == (step == 3)
    onehot = slice(64 * 64 + 63 + 21, 64 * 64 + 63 + 21 + 4)
    assert np.all(obs[:, onehot] == [1, 0, 0, 0])  # the next episodes have begun
    for info in infos:
        assert info["terminal_observation"].shape == obs.shape[1:]
        assert info["terminal_observation"][onehot].tolist() == [0, 0, 0, 1]
        assert info["joint_error_mm"] > 0 and "golden" in info
    picks = NativeVecEnv(envs, form="image", discrete=True)
    picks.reset()
    _, rewards, *_ = picks.step(np.array([0, 1, 3]))
    assert np.all(np.isfinite(rewards))


def test_a_residual_policy_trained_on_the_error_reward_writes_its_curves(tmp_path):
    import csv

    from handsearch.rl.train import train_ppo

    path = tmp_path / "residual.pt"
    trained = train_ppo(path, timesteps=64, samples=6, frames=4, n_envs=4, action="residual",
                        reward="error", form="flat", eval_frames=4, eval_every=32,
                        progress=False)  # fmt: skip
    steps = [row[0] for row in trained.curve]
    assert steps[0] == 0 and steps[-1] >= 64 and len(steps) >= 3
    assert set(trained.references) == {"mean", "naive"}
    rows = list(csv.reader(path.with_suffix(".curve.csv").open()))
    assert rows[0] == ["timesteps", "eval_return", "eval_error_mm"]
    refs = {row[0]: float(row[2]) for row in rows if row[0].startswith("reference:")}
    assert refs["reference:mean"] == pytest.approx(trained.references["mean"].error_mm, abs=1e-3)
    # starts there: an untrained policy's near-zero residuals, in units of the proposals'
    # spread (the 40,000-frame forest's leaves: 0.8 mm off on these 4 frames)
    assert trained.curve[0][2] == pytest.approx(refs["reference:mean"], abs=1.5)
    policy = load_policy(path)
    assert policy.action == "residual" and policy.spread
    _runs_inside_hso(path)


def test_a_zero_residual_policy_answers_with_the_proposals_mean():
    """The rl optimizer reads a residual action as the environment does."""
    from handsearch.rl.actions import proposal_spread, residual_to_joints

    rng = np.random.default_rng(0)
    proposals = rng.uniform(-0.5, 0.5, (2, 6, 18))
    mean, std = proposal_spread(proposals)
    np.testing.assert_allclose(residual_to_joints(np.zeros((2, 18)), mean, std), mean)
    top = residual_to_joints(np.ones((2, 18)), mean, std)
    np.testing.assert_allclose(top, np.clip(mean + 3 * std, -1, 1), atol=1e-6)


def test_the_single_file_ppo_example_trains_and_evaluates():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parents[1] / "examples" / "cleanrl_ppo.py"
    out = subprocess.run([sys.executable, str(script), "--total-timesteps", "128", "--num-envs",
                          "4", "--num-steps", "8", "--frames", "4", "--eval-frames", "4",
                          "--proposals", "forest"], capture_output=True, text=True, timeout=300,
                         check=True).stdout.splitlines()  # fmt: skip
    assert sum(line.startswith("iteration ") for line in out) == 4
    words = out[-1].split()
    assert words[0] == "heldout_error_mm" and words[2] == "reference_error_mm"
    assert 0 < float(words[1]) < 200 and 0 < float(words[3]) < 200


def test_the_rl_variants_use_one_shipped_residual_policy_per_regressor(tmp_path):
    from handsearch.search.grid import Cell, _config
    from handsearch.search.variants import build

    for variant, policy in (("HS_FO_R", "rl"), ("HS_CO_R", "rl-cnn")):
        hso, spec = build(variant, chains=2, samples=4)
        assert hso.optimizer_options.get("policy", "rl") == policy
        shipped = load_policy(default_model_path("cnn").parent / f"{policy}.pt")
        assert shipped.action == "residual" and shipped.spread
        assert shipped.meta["regressor"] == spec.regressor
    import shutil

    shutil.copyfile(default_model_path("cnn").parent / "rl-cnn.pt", tmp_path / "mine.pt")
    hso, _ = build("HS_CO_R", chains=2, samples=4, options={"policy": str(tmp_path / "mine.pt")})
    assert hso.optimizer_options["policy"] == str(tmp_path / "mine.pt")  # the user's wins
    config = _config(Cell("HS_CO_R", 100, 150), "synthetic:third:test", 10, 0)
    assert config["inputs"]["policy"] is not None  # a retrained policy reruns the cell


def test_a_search_policy_runs_inside_hso(tmp_path):
    from handsearch.rl.train import train_ppo

    path = tmp_path / "search.pt"
    trained = train_ppo(path, timesteps=32, samples=6, frames=4, n_envs=4, action="search",
                        search_samples=4, reward="error", form="flat", eval_frames=4,
                        eval_every=0, progress=False)  # fmt: skip
    assert set(trained.references) == {"mean", "naive"}
    policy = load_policy(path)
    assert policy.action == "search"
    _runs_inside_hso(path)


def test_a_sac_policy_saves_loads_answers_alike_and_runs_inside_hso(tmp_path):
    from handsearch.rl.train import train_ppo

    path = tmp_path / "sac.pt"
    trained = train_ppo(path, timesteps=48, samples=6, frames=4, n_envs=4, algo="sac",
                        action="residual", reward="error", form="flat", eval_frames=4,
                        eval_every=0, progress=False)  # fmt: skip
    assert trained.curve[0][0] == 0 and len(trained.curve) == 2
    loaded = load_policy(path)
    assert loaded.meta["algo"] == "sac" and loaded.meta["kind"] == "sac"
    rng = np.random.default_rng(0)
    obs = encode_observations(rng.uniform(-1, 1, (3, 64, 64)), rng.uniform(-1, 1, (3, 21, 3)),
                              np.zeros((3, 21)), 1, rng.uniform(-1, 1, (3, 6, 18)), form="flat",
                              spread=True)  # fmt: skip
    a = trained.policy.candidates(obs, 4, np.random.default_rng(1))
    b = loaded.candidates(obs, 4, np.random.default_rng(1))
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert a.shape == (3, 4, 18) and np.all(np.abs(a) < 1)  # squashed by tanh
    assert not np.allclose(a[:, 0], a[:, 1])  # the deterministic action, then samples
    _runs_inside_hso(path)


def test_sac_refuses_a_pick_a_proposal_policy(tmp_path):
    from handsearch.rl.train import train_ppo

    with pytest.raises(ValueError, match="SAC acts in continuous spaces"):
        train_ppo(tmp_path / "x.pt", timesteps=8, algo="sac", discrete=True, progress=False)


def _runs_inside_hso(path) -> None:
    """The policy file at ``path`` drives the rl optimizer in HSO to poses near the truth."""
    from handsearch.data.synthetic import SyntheticConfig, generate_frames
    from handsearch.regressors.zoo import load_regressor
    from handsearch.search import HSO

    frames = list(generate_frames(2, SyntheticConfig(view="third"), seed=11))
    hso = HSO(load_regressor("forest"), "rl", chains=3, samples=10,
              optimizer_options={"policy": str(path)})  # fmt: skip
    for e, f in zip(hso.estimate(frames, rng=0), frames):
        assert np.linalg.norm(e.pose - f.joints, axis=1).mean() < 100


def test_chains_of_one_frame_share_the_image_features_and_answer_alike():
    import torch

    from handsearch.rl.policy import PolicyFile, build_policy

    shipped = load_policy(default_model_path("cnn").parent / "rl.pt")
    plain = build_policy(shipped.meta)  # the same network without the sharing
    plain.load_state_dict(shipped.policy.state_dict())
    plain = PolicyFile(plain.eval(), shipped.meta)
    rng = np.random.default_rng(0)
    frames, chains, m = 2, 3, shipped.samples
    depth = np.repeat(rng.uniform(-1, 1, (frames, 64, 64)), chains, axis=0)
    obs = encode_observations(depth, rng.uniform(-1, 1, (6, 21, 3)), np.zeros((6, 21)), 1,
                              rng.uniform(-1, 1, (6, m, 18)), spread=True)  # fmt: skip
    cnn = shipped.policy.features_extractor.extractors["depth"]
    seen = []
    hook = cnn.cnn.register_forward_hook(lambda mod, args, out: seen.append(len(args[0])))
    try:
        a = shipped.candidates(obs, 4, np.random.default_rng(1))
    finally:
        hook.remove()
    b = plain.candidates(obs, 4, np.random.default_rng(1))
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert seen == [frames]  # one image network pass per distinct frame, not per chain
    assert list(shipped.policy.state_dict()) == list(plain.policy.state_dict())
    assert not torch.equal(torch.as_tensor(a[:, 0]), torch.as_tensor(a[:, 1]))


@pytest.mark.parametrize(("action", "form", "share"),
                         [("params", "image", False), ("joints", "flat", True),
                          ("search", "image", True), ("parts", "image", True)])  # fmt: skip
def test_a_pose_refine_policy_trains_saves_and_loads(tmp_path, action, form, share):
    from handsearch.rl.train import train_ppo

    path = tmp_path / f"refine-{action}.pt"
    trained = train_ppo(path, env="PoseRefine-v0", timesteps=40, frames=4, n_envs=4,
                        action=action, form=form, reward="error", eval_frames=4,
                        eval_every=0, progress=False, share_features=share,
                        learning_rate=1e-4)  # fmt: skip
    extra = {"random part"} if action == "parts" else set()
    assert set(trained.references) == {"start", "search", "oracle"} | extra
    start = trained.references["start"]
    assert start.mean_return == pytest.approx(0.0, abs=1e-9)  # no step: no gain, no loss
    assert 0 < start.error_mm < 100 and len(trained.curve) == 2
    assert np.isfinite(trained.references["search"].error_mm)
    assert trained.references["oracle"].error_mm < start.error_mm  # the headroom
    assert path.with_suffix(".curve.png").is_file()
    loaded = load_policy(path)
    assert (loaded.env, loaded.action, loaded.form) == ("PoseRefine-v0", action, form)
    assert loaded.policy.share_features_extractor is share
    assert loaded.meta["learning_rate"] == 1e-4
    shape = {"params": (1, 3, 26), "joints": (1, 3, 63), "search": (1, 3, 52),
             "parts": (1, 3)}[action]  # the parts form: the three likeliest parts  # fmt: skip
    obs = trained.policy.policy.observation_space.sample()
    batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
    a = trained.policy.candidates(batch, 3, np.random.default_rng(0))
    np.testing.assert_allclose(a, loaded.candidates(batch, 3, np.random.default_rng(0)),
                               atol=1e-6)  # fmt: skip
    assert a.shape == shape
    # a full-pose policy cannot answer HSO's layers, and says so
    from handsearch.optimizers.rl_policy import RLPolicy

    with pytest.raises(ValueError, match="needs a HierarchicalPose-v0 policy"):
        RLPolicy(str(path)).initial_needed(100)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"action": "residual"}, "unknown action form 'residual' for PoseRefine-v0"),
    ({"reward": "silver"}, "unknown reward 'silver'"),
    ({"discrete": True}, "no pick-a-proposal form"),
    ({"action": "parts", "algo": "sac"}, "a parts policy needs ppo or a2c"),
    ({"env": "CartPole-v1"}, "train rl supports"),
])  # fmt: skip
def test_pose_refine_training_refuses_options_of_the_other_env(tmp_path, kwargs, message):
    from handsearch.rl.train import train_ppo

    with pytest.raises(ValueError, match=message):
        train_ppo(tmp_path / "x.pt", **{"env": "PoseRefine-v0", **kwargs}, progress=False)
    assert not (tmp_path / "x.pt").exists()


def test_the_golden_search_reference_never_raises_the_golden_energy():
    import gymnasium as gym

    import handsearch.envs  # noqa: F401
    from handsearch.rl.evaluate import search_answers

    env = gym.make_vec("handsearch/PoseRefine-v0", num_envs=3, frames=3).unwrapped
    env.reset(seed=0, options={"frame": np.arange(3)})
    answer = search_answers(env, candidates=8)
    energies = [env._golden.copy()]
    for _ in range(4):
        env.step(answer(None))
        energies.append(env._golden.copy())
    assert np.all(np.diff(energies, axis=0) <= 1e-12)  # "no step" is always a candidate
    assert np.any(energies[-1] < energies[0])
    with pytest.raises(ValueError, match=">= 1 candidate"):
        search_answers(env, candidates=0)
    with pytest.raises(ValueError, match="by must be"):
        search_answers(env, by="silver")
    env.reset(seed=0, options={"frame": np.arange(3)})
    oracle, errors = search_answers(env, candidates=8, by="error"), []
    for _ in range(4):
        errors.append(env.step(oracle(None))[4]["joint_error_mm"].mean(1))
    assert np.all(np.diff(errors, axis=0) <= 1e-9)


def test_refine_encoding_scales_state_and_stacks_both_crops():
    import gymnasium as gym

    import handsearch.envs  # noqa: F401
    from handsearch.rl.observations import depth_to_uint8
    from handsearch.rl.refine_observations import encode_refine, refine_observation_space
    from handsearch.rl.vec_env import RefineVecEnv

    env = gym.make_vec("handsearch/PoseRefine-v0", num_envs=2, frames=4)
    adapter = RefineVecEnv(env)
    encoded = adapter.reset()
    assert adapter.observation_space == refine_observation_space("params")
    assert adapter.observation_space.contains({k: v[0] for k, v in encoded.items()})
    raw = adapter._raw
    np.testing.assert_array_equal(encoded["depth"][:, 0], depth_to_uint8(raw["depth"]))
    np.testing.assert_array_equal(encoded["depth"][:, 1], depth_to_uint8(raw["rendered"]))
    assert not np.array_equal(encoded["depth"][:, 0], encoded["depth"][:, 1])
    assert np.all(encoded["state"][:, -1] == 0)  # no step gone yet
    encoded, *_ = adapter.step(np.zeros((2, 26)))
    assert np.allclose(encoded["state"][:, -1], 0.1)  # one of ten
    for _ in range(9):
        encoded, _, done, infos = adapter.step(np.zeros((2, 26)))
    assert done.all() and np.all(encoded["state"][:, -1] == 0)  # new episodes
    # the 10 steps are the task: the end is terminal for the learner, not a cut
    assert [info["TimeLimit.truncated"] for info in infos] == [False, False]
    assert infos[0]["terminal_observation"]["state"][-1] == 1.0
    with pytest.raises(ValueError, match="needs params_bounds"):
        encode_refine(raw, 10)
