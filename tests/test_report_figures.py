"""The report's figures: drawn without pyplot's global state, every line distinguishable."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.colors import to_hex

from handsearch.metrics import success_curves
from handsearch.regressors.zoo import default_model_path

# Draw every kind of figure the library makes, then report the backend and pyplot's state.
_DRAW_EVERYTHING = """
import json, os, sys, tempfile
from pathlib import Path
import numpy as np
{setup}
os.environ["HANDSEARCH_CACHE"] = {cache!r}
import handsearch.report.canvas, handsearch.report.curves, handsearch.report.distributions
import handsearch.report.frames, handsearch.report.grid, handsearch.report.styles
import handsearch.report.training
from handsearch.data.synthetic import SyntheticConfig, generate_frames
from handsearch.metrics import success_curves
from handsearch.report.curves import plot_success_curves
from handsearch.report.distributions import plot_dist_success
from handsearch.report.frames import plot_frame, save_figure
from handsearch.report.training import plot_validation
from handsearch.rl.train import plot_curve

out = Path(tempfile.mkdtemp())
frame = next(iter(generate_frames(1, SyntheticConfig(view="third"), seed=1)))
curves = success_curves(np.random.default_rng(0).gamma(4, 4, (20, 21)))
save_figure(plot_success_curves([("a", curves), ("b", curves)]), out / "curves.png")
save_figure(plot_frame(frame), out / "frame.png")
t = [0.0, 10.0, 20.0]
success = {{"thresholds_mm": t, "visible": {{"sample": [0.1, 0.5, 0.9], "min_of_5": [0.2, 0.6, 1]}},
           "occluded": {{"sample": None, "min_of_5": None}}}}
save_figure(plot_dist_success(success), out / "dist.png")
plot_validation([[10.0, 12, 14, 16], [8, 9, 11, 12]], out / "val.png", "val")
from handsearch.rl.evaluate import Evaluation
curve = type("Curve", (), {{"timesteps": [1, 2, 3], "returns": [-1.0, -0.5, -0.2],
                            "curve": [(0, -1.0, 20.0), (3, -0.2, 18.0)],
                            "references": {{"mean": Evaluation(0.0, 19.0, 2)}},
                            "losses": []}})()
plot_curve(curve, out / "rl.png", {{"discrete": True, "env": "e", "regressor": "forest",
                                     "samples": 4, "reward": "error", "eval_frames": 2,
                                     "algo": "ppo"}})
if {envs}:
    import gymnasium as gym
    import handsearch.envs
    for env_id in ("handsearch/HierarchicalPose-v0", "handsearch/PoseRefine-v0"):
        env = gym.make(env_id, frames=2, render_mode="rgb_array")
        env.reset(seed=0)
        assert env.render().ndim == 3
import matplotlib
pyplot = sys.modules.get("matplotlib.pyplot")
print(json.dumps({{"backend": matplotlib.get_backend(), "pyplot": pyplot is not None,
                  "open": pyplot.get_fignums() if pyplot else [],
                  "files": sorted(p.name for p in out.iterdir())}}))
"""

HAVE_FOREST = default_model_path("forest").is_file()


def draw_everything(setup: str, cache: str) -> dict:
    import json

    code = _DRAW_EVERYTHING.format(setup=textwrap.dedent(setup), cache=cache, envs=HAVE_FOREST)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    ("setup", "backend", "open_figures"),
    [
        ('import matplotlib\nmatplotlib.use("pdf")', "pdf", None),
        ('import matplotlib.pyplot as plt\nplt.switch_backend("svg")\nplt.figure()', "svg", [1]),
    ],
    ids=["pdf-without-pyplot", "svg-with-a-pyplot-figure"],
)
def test_drawing_keeps_the_users_backend_and_leaves_no_pyplot_figure(
    setup, backend, open_figures, tmp_path_factory
):
    """Importing the report modules, drawing each figure and rendering the envs choose no
    backend: the one the user set stays, pyplot is not imported for it, and the user's
    own figure is the only one open afterwards."""
    cache = str(tmp_path_factory.getbasetemp() / "cache")
    state = draw_everything(setup, cache)
    assert state["backend"] == backend
    if open_figures is None:
        assert not state["pyplot"]  # nothing imported pyplot
    else:
        assert state["open"] == open_figures
    assert state["files"] == ["curves.png", "dist.png", "frame.png", "rl.png", "val.png"]


def test_save_figure_writes_a_png_atomically_and_closes_a_pyplot_figure(tmp_path):
    import matplotlib.pyplot as plt

    from handsearch.report.canvas import new_figure
    from handsearch.report.frames import save_figure

    fig = new_figure(figsize=(2, 2))
    fig.subplots().plot([0, 1], [1, 0])
    save_figure(fig, tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pyfig = plt.figure()
    save_figure(pyfig, tmp_path / "b.png")
    assert pyfig.number not in plt.get_fignums()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]  # no temp file left


def line_keys(ax) -> list[tuple[str, str, str]]:
    return [(to_hex(line.get_color()), line.get_linestyle(), line.get_marker())
            for line in ax.get_lines()]  # fmt: skip


def test_twelve_success_curves_are_each_a_distinct_colour_style_and_marker():
    from handsearch.report.curves import plot_success_curves

    rng = np.random.default_rng(0)
    curves = [(f"method {i}", success_curves(rng.gamma(4, 2 + i, (10, 21)))) for i in range(12)]
    fig = plot_success_curves(curves)
    for ax in fig.axes:
        keys = line_keys(ax)
        assert len(keys) == 12 and len(set(keys)) == 12
        assert len({colour for colour, _, _ in keys[:10]}) == 10  # the first ten: ten colours
    legend = fig.axes[-1].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [name for name, _ in curves]


def test_line_styles_are_unique_for_two_hundred_lines():
    from handsearch.report.styles import line_style

    keys = {(to_hex(s["color"]), s["linestyle"], s["marker"])
            for s in (line_style(i) for i in range(200))}  # fmt: skip
    assert len(keys) == 200


def fake_result(key: str, layers: list[float]) -> SimpleNamespace:
    return SimpleNamespace(cell=SimpleNamespace(key=key), metrics={"per_layer_mm": layers})


def test_twelve_methods_have_distinct_bars_in_the_layer_figure():
    from handsearch.report.grid import _fig_layers

    fig = _fig_layers([fake_result(f"m{i}", [10.0 + i, 11, 12, 13]) for i in range(12)])
    (ax,) = fig.axes
    styles = {(to_hex(c.patches[0].get_facecolor()), c.patches[0].get_hatch())
              for c in ax.containers}  # fmt: skip
    assert len(ax.containers) == 12 and len(styles) == 12
