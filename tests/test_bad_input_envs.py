"""Bad input to the environments: every case ends in one error that names what was wrong.

Constructor arguments (single and native vector versions of both environments),
``reset`` options, actions and regressor files. Each case asserts the error's type
and that its message names the argument, option or file; sizes that cannot fit are
refused before anything is allocated.
"""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest

from handsearch.regressors.zoo import default_model_path

pytestmark = pytest.mark.skipif(not default_model_path("forest").is_file(),
                                reason="no shipped forest model")  # fmt: skip

HIER = "handsearch/HierarchicalPose-v0"
REFINE = "handsearch/PoseRefine-v0"
HUGE = 10**12


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HANDSEARCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
        yield


def make(env_id: str, vector: bool, **kwargs):
    import handsearch.envs  # noqa: F401

    kwargs.setdefault("frames", 12)
    if vector:
        kwargs.setdefault("num_envs", 2)
        return gym.make_vec(env_id, vectorization_mode="vector_entry_point", **kwargs)
    return gym.make(env_id, **kwargs)


def raises(error: type[Exception], *names: str):
    """``pytest.raises`` of ``error`` whose message names each of ``names``."""
    return pytest.raises(error, match="(?s)" + "".join(f"(?=.*{re.escape(n)})" for n in names))


# --- constructor arguments ------------------------------------------------------------
COMMON = [
    ("frames", 0, ValueError),
    ("frames", -3, ValueError),
    ("frames", "12", TypeError),
    ("frames", math.nan, TypeError),
    ("frames", 2.5, TypeError),
    ("frames", True, TypeError),
    ("frames", HUGE**2, ValueError),  # refused before anything is generated
    ("reward_scale", math.nan, ValueError),
    ("reward_scale", math.inf, ValueError),
    ("reward_scale", "0.1", TypeError),
    ("reward_scale", None, TypeError),
    ("render_mode", "ansi", ValueError),
    ("regressor", "tree", ValueError),
    ("regressor", 3, TypeError),
    ("regressor", None, TypeError),
    ("data", 3, TypeError),
    ("data", None, TypeError),
]
HIER_ARGS = [arg for arg in COMMON if arg[:2] != ("data", None)] + [  # None: the default data
    ("samples", math.nan, TypeError),
    ("samples", "16", TypeError),
    ("samples", 16.0, TypeError),
    ("samples", 0, ValueError),
    ("samples", -1, ValueError),
    ("samples", HUGE, ValueError),  # 16 TiB of proposals: refused before allocating
    ("reward", "bronze", ValueError),
    ("reward", 3, TypeError),
    ("reward", {"bronze": 1.0}, ValueError),
    ("reward", {}, ValueError),
    ("reward", {"error": math.nan}, ValueError),
    ("reward", {"silver": "1"}, ValueError),
    ("action", "relative", ValueError),
    ("action", None, ValueError),
    ("split", "val", ValueError),
]
REFINE_ARGS = COMMON + [
    ("action_space", "bones", ValueError),
    ("action_space", None, ValueError),
    ("max_steps", 0, ValueError),
    ("max_steps", "5", TypeError),
    ("max_steps", math.nan, TypeError),
    ("max_steps", 2.5, TypeError),
    ("max_steps", 10**30, ValueError),
] + [(step, value, error) for step in ("rotation_step", "translation_step", "angle_step",
                                        "joint_step")
     for value, error in ((0, ValueError), (-1.0, ValueError), (math.nan, ValueError),
                          (math.inf, ValueError), ("1", TypeError))]  # fmt: skip
VECTOR_ARGS = [
    ("num_envs", 0, ValueError),
    ("num_envs", "2", TypeError),
    ("num_envs", 2.0, TypeError),
    ("num_envs", math.nan, TypeError),
    ("num_envs", HUGE, ValueError),
    ("max_episode_steps", 0, ValueError),
    ("max_episode_steps", "3", TypeError),
    ("max_episode_steps", math.nan, TypeError),
]


def _ids(cases):
    return [f"{name}={value!r}" for name, value, _ in cases]


@pytest.mark.parametrize("vector", [False, True], ids=["single", "vector"])
@pytest.mark.parametrize(("name", "value", "error"), HIER_ARGS, ids=_ids(HIER_ARGS))
def test_hierarchical_pose_refuses_bad_arguments_by_name(name, value, error, vector):
    with raises(error, name):
        make(HIER, vector, **{name: value})


@pytest.mark.parametrize("vector", [False, True], ids=["single", "vector"])
@pytest.mark.parametrize(("name", "value", "error"), REFINE_ARGS, ids=_ids(REFINE_ARGS))
def test_pose_refine_refuses_bad_arguments_by_name(name, value, error, vector):
    with raises(error, name):
        make(REFINE, vector, **{name: value})


@pytest.mark.parametrize("env_id", [HIER, REFINE])
@pytest.mark.parametrize(("name", "value", "error"), VECTOR_ARGS, ids=_ids(VECTOR_ARGS))
def test_vector_envs_refuse_bad_vector_arguments_by_name(env_id, name, value, error):
    with raises(error, name):
        make(env_id, True, **{name: value})


@pytest.mark.parametrize("vector", [False, True], ids=["single", "vector"])
@pytest.mark.parametrize("env_id", [HIER, REFINE])
def test_a_render_mode_that_is_not_a_string_is_refused_by_name(env_id, vector):
    """Constructed directly: ``gym.make`` itself calls ``render_mode.endswith`` first."""
    import handsearch.envs  # noqa: F401

    spec = gym.spec(env_id)
    entry = spec.vector_entry_point if vector else spec.entry_point
    module, name = entry.split(":")
    cls = getattr(__import__(module, fromlist=[name]), name)
    with raises(ValueError, "render_mode"):
        cls(frames=12, render_mode=1)


def test_sizes_that_cannot_fit_are_refused_before_allocating(monkeypatch):
    """The size check comes first: numpy is never asked for the memory."""
    calls = []
    real = np.zeros

    def counting(shape, *args, **kwargs):
        calls.append(shape)
        return real(shape, *args, **kwargs)

    monkeypatch.setattr(np, "zeros", counting)
    with raises(ValueError, "samples", "GiB"):
        make(HIER, False, samples=HUGE)
    with raises(ValueError, "num_envs", "GiB"):
        make(HIER, True, num_envs=HUGE)
    assert calls == []


# --- reset options ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def envs():
    """One of each environment, reset once, shared by the option and action cases."""
    made = {
        "hier": make(HIER, False),
        "hier_vec": make(HIER, True),
        "refine": make(REFINE, False),
        "refine_vec": make(REFINE, True),
    }
    for env in made.values():
        env.reset(seed=0)
    return made


SINGLE_OPTIONS = [
    ("abc", TypeError, ("options",)),
    (["frame"], TypeError, ("options",)),
    ({"fram": 3}, ValueError, ("'fram'", "frame")),
    ({"frame": 1, "seed": 2}, ValueError, ("'seed'", "frame")),
    ({"frame": "a"}, TypeError, ("options['frame']",)),
    ({"frame": math.nan}, TypeError, ("options['frame']",)),
    ({"frame": 1.5}, TypeError, ("options['frame']",)),
    ({"frame": True}, TypeError, ("options['frame']",)),
    ({"frame": -1}, ValueError, ("options['frame']", "0..11")),
    ({"frame": 12}, ValueError, ("options['frame']", "0..11")),
]


@pytest.mark.parametrize("env", ["hier", "refine"])
@pytest.mark.parametrize(("options", "error", "names"), SINGLE_OPTIONS,
                         ids=[repr(o) for o, *_ in SINGLE_OPTIONS])  # fmt: skip
def test_single_envs_refuse_bad_reset_options_by_name(envs, env, options, error, names):
    with raises(error, *names):
        envs[env].reset(options=options)
    _, info = envs[env].reset(options={"frame": np.int64(3)})  # a numpy integer is fine
    assert info["frame"] == 3


VECTOR_OPTIONS = [
    ("hier_vec", "abc", TypeError, ("options",)),
    ("hier_vec", {"frame": 1}, ValueError, ("'frame'", "one per copy reset")),
    ("hier_vec", {"frame": [0, 1.5]}, ValueError, ("'frame'", "integer")),
    ("hier_vec", {"frame": [0, 99]}, ValueError, ("'frame'", "0..")),
    ("hier_vec", {"seed": 1}, ValueError, ("'seed'", "reset_mask")),
    ("hier_vec", {"reset_mask": [True, True]}, ValueError, ("reset_mask",)),
    ("refine_vec", "abc", TypeError, ("options",)),
    ("refine_vec", {"frame": 1}, ValueError, ("'frame'", "one per copy reset")),
    ("refine_vec", {"frame": [0, 1.5]}, ValueError, ("'frame'", "integer")),
    ("refine_vec", {"frame": [0, 12]}, ValueError, ("'frame'", "0..11")),
    ("refine_vec", {"seed": 1}, ValueError, ("'seed'", "reset_mask")),
    ("refine_vec", {"reset_mask": np.zeros(2, bool)}, ValueError, ("reset_mask", "at least")),
    ("refine_vec", {"reset_mask": [True, True]}, ValueError, ("reset_mask",)),
]


@pytest.mark.parametrize(("env", "options", "error", "names"), VECTOR_OPTIONS,
                         ids=[f"{e}-{o!r}" for e, o, *_ in VECTOR_OPTIONS])  # fmt: skip
def test_vector_envs_refuse_bad_reset_options_by_name(envs, env, options, error, names):
    with raises(error, *names):
        envs[env].reset(options=options)


# --- actions ------------------------------------------------------------------------------
ACTIONS = [
    ("hier", np.zeros((3, 6)), ValueError, ("action must have shape (18,)", "(3, 6)")),
    ("hier", np.zeros((1, 18)), ValueError, ("action must have shape (18,)",)),
    ("hier", np.zeros(15), ValueError, ("action must have shape (18,)",)),
    ("hier", None, ValueError, ("action must have shape",)),
    ("hier", np.full(18, "a"), TypeError, ("action", "dtype")),
    ("hier", np.zeros(18, dtype=complex), TypeError, ("action", "dtype")),
    ("hier", np.full(18, np.nan), ValueError, ("action", "NaN")),
    ("hier_vec", np.zeros((2, 3, 6)), ValueError, ("actions must have shape (2, 18)",)),
    ("hier_vec", np.zeros(36), ValueError, ("actions must have shape (2, 18)",)),
    ("hier_vec", np.full((2, 18), np.inf), ValueError, ("actions", "NaN or inf")),
    ("refine", np.zeros((2, 13)), ValueError, ("action must have shape (26,)",)),
    ("refine", np.zeros(63), ValueError, ("action must have shape (26,)",)),
    ("refine", np.full(26, "x"), TypeError, ("action", "dtype")),
    ("refine_vec", np.zeros(52), ValueError, ("actions must have shape (2, 26)",)),
    ("refine_vec", np.zeros((2, 2, 13)), ValueError, ("actions must have shape (2, 26)",)),
    ("refine_vec", np.full((2, 26), np.nan), ValueError, ("actions", "NaN")),
]


@pytest.mark.parametrize(("env", "action", "error", "names"), ACTIONS,
                         ids=[f"{e}-{np.shape(a)}-{np.asarray(a).dtype}"
                              for e, a, *_ in ACTIONS])  # fmt: skip
def test_actions_are_checked_whole_before_use(envs, env, action, error, names):
    with raises(error, *names):
        envs[env].step(action)


def test_a_refused_action_changes_nothing(envs):
    env = envs["hier"].unwrapped
    env.reset(seed=1)
    before = env._obs()
    with pytest.raises(ValueError):
        env.step(np.zeros((3, 6)))
    after = env._obs()
    for key in before:
        np.testing.assert_array_equal(before[key], after[key])
    env.step([0.0] * 18)  # a list of the right length is an action
    assert env._obs()["layer"] == 1


# --- regressor files ----------------------------------------------------------------------
def test_regressor_files_that_are_not_models_are_refused_naming_the_file(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("not a model")
    with raises(ValueError, str(text)):
        make(HIER, False, regressor=str(text))
    missing = tmp_path / "missing.pt"
    with raises(FileNotFoundError, str(missing)):
        make(REFINE, False, regressor=str(missing))
    odd = tmp_path / "model.pkl"
    odd.write_bytes(b"\x80\x04N.")
    with raises(ValueError, str(odd), ".npz", ".pt"):
        make(HIER, True, regressor=odd)


@pytest.mark.skipif(not (default_model_path("cnn").parent / "rl.pt").is_file(),
                    reason="no shipped policy file")  # fmt: skip
def test_a_policy_file_is_not_taken_for_a_regressor(tmp_path):
    policy = default_model_path("cnn").parent / "rl.pt"
    with raises(ValueError, str(policy), "not a regressor"):
        make(HIER, False, regressor=str(policy))


def test_a_model_file_of_a_kind_the_header_does_not_name_is_refused(tmp_path):
    import io
    import json

    with np.load(default_model_path("forest"), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays["meta"].tobytes().decode())
    meta["kind"] = "oak"
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path = tmp_path / "oak.npz"
    path.write_bytes(buffer.getvalue())
    with raises(ValueError, str(path), "'oak'"):
        make(HIER, False, regressor=str(path))


def _without_hands(env, bad):
    """Make the frames ``bad`` of ``env``'s cache fail as a frame without a hand does."""
    from handsearch.localize.blob import NoHandError

    cache = env.unwrapped._cache
    build = cache._build

    def failing(index):
        if index in bad:
            raise NoHandError(f"frame {index}: no hand-sized blob near the centre")
        return build(index)

    cache._build = failing
    return cache


@pytest.mark.parametrize("vector", [False, True])
def test_episodes_never_start_on_a_frame_without_a_hand(vector):
    from handsearch.localize.blob import NoHandError

    env = make(HIER, vector, frames=6)
    cache = _without_hands(env, {1, 3, 4})
    drawn = set()
    for seed in range(12):
        _, info = env.reset(seed=seed)
        drawn.update(np.atleast_1d(info["frame"]).tolist())
    assert drawn <= {0, 2, 5} and len(drawn) > 1
    assert cache.skipped and cache.skipped <= {1, 3, 4}
    with pytest.raises(NoHandError, match="frame 3"):  # a frame asked for by name is refused
        env.reset(options={"frame": np.array([3, 3]) if vector else 3})
    cache.skipped.update(range(6))  # now every frame is set aside
    with pytest.raises(NoHandError, match="none of the 6 frames"):
        env.reset(seed=99)
