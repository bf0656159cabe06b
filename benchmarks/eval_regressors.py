"""Accuracy of the regressors and of their proposal distributions on a held-out test set.

On the built-in third-person test set ``synthetic:third:test`` (seed 7, realistic;
training used seed 1), cropped where inference crops (``--center``, default refined),
for each regressor that has a model:

* the mean joint error per layer (mm) used deterministically — each layer's mean,
  chained through the hierarchy (``Regressor.predict``);
* the quality of the distribution (Chapter 5.4.2, Fig. 5.7): for each layer, given the
  true earlier layers, the lowest mean joint error of the layer among ``m`` samples,
  for m = 1 … 150.

Writes ``OUT/regressors.json`` and ``OUT/min_of_m.png`` and prints the tables.

    python benchmarks/eval_regressors.py --frames 300 --out runs/regressors
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from handsearch.data.sources import load_frames
from handsearch.hand import LAYERS
from handsearch.localize.centers import resolve_center
from handsearch.metrics import joint_errors
from handsearch.names import DEFAULT_CENTER
from handsearch.regressors import Context, CropBatch
from handsearch.regressors.training import layer_errors_mm
from handsearch.regressors.zoo import REGRESSORS, default_model_path, load_regressor
from handsearch.report.frames import save_figure

M_VALUES = (1, 2, 5, 10, 20, 50, 100, 150)


def min_of_m(model, batch: CropBatch, rng: np.random.Generator) -> np.ndarray:
    """``(4, len(M_VALUES))`` lowest layer error (mm) among m samples, earlier layers true."""
    fixed = batch.joints[:, None].astype(np.float64)
    truth = batch.to_xyz(batch.joints)
    n, m_max = len(batch), max(M_VALUES)
    out = np.zeros((4, len(M_VALUES)))
    for layer in range(4):
        ids = list(LAYERS[layer])
        samples = model.propose(batch, Context(layer, fixed)).sample(m_max, rng)
        xyz = batch.to_xyz(samples[:, 0].reshape(n, m_max, len(ids), 3))
        err = joint_errors(xyz.reshape(n * m_max, len(ids), 3),
                           np.repeat(truth[:, ids], m_max, axis=0))  # fmt: skip
        err = err.reshape(n, m_max, len(ids)).mean(axis=-1)  # (B, m)
        for k, m in enumerate(M_VALUES):
            out[layer, k] = err[:, :m].min(axis=1).mean()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=300, help="test frames")
    parser.add_argument("--data", default="synthetic:third:test", help="data spec")
    parser.add_argument("--center", default=DEFAULT_CENTER, help="crop centres (as run --center)")
    parser.add_argument("--out", default="runs/regressors", help="output directory")
    args = parser.parse_args()
    frames = list(load_frames(args.data, args.frames))
    centers = resolve_center(args.center).centers(frames, range(len(frames)))
    batch = CropBatch.from_frames(frames, centers=centers)
    rng = np.random.default_rng(0)
    result: dict = {"frames": args.frames, "data": args.data, "center": args.center,
                    "m": list(M_VALUES), "models": {}}  # fmt: skip
    for name in REGRESSORS:
        if not default_model_path(name).is_file():
            print(f"{name}: no shipped model, skipped")
            continue
        model = load_regressor(name)
        per_layer = layer_errors_mm(model.predict(batch), batch)
        result["models"][name] = {
            "per_layer_mm": [round(float(x), 2) for x in per_layer],
            "mean_mm": round(float(per_layer.mean()), 2),
            "min_of_m_mm": np.round(min_of_m(model, batch, rng), 2).tolist(),
        }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "regressors.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'regressor':<16} " + " ".join(f"L{i:<6}" for i in range(4)) + " mean")
    for name, r in result["models"].items():
        print(f"{name:<16} " + " ".join(f"{x:<7.1f}" for x in r["per_layer_mm"])
              + f" {r['mean_mm']:.1f}")  # fmt: skip
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.4), sharey=True)
    for name, r in result["models"].items():
        curve = np.array(r["min_of_m_mm"])
        for layer, ax in enumerate(axes):
            ax.plot(M_VALUES, curve[layer], marker="o", ms=3, label=name)
    for layer, ax in enumerate(axes):
        ax.set_xscale("log")
        ax.set_title(f"layer {layer}")
        ax.set_xlabel("samples m")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("lowest error among m samples (mm)")
    axes[-1].legend(fontsize=8)
    save_figure(fig, out / "min_of_m.png")
    print(f"wrote {out / 'regressors.json'} and {out / 'min_of_m.png'}")


if __name__ == "__main__":
    main()
