"""Fig. 4.12: the in-plane rotation left after each stage that estimates it.

The spatial attention of Chapter 4.5 rotates every patch by the in-plane angle θ of the
current palm estimate (the direction wrist -> middle MCP in the image,
:func:`handsearch.regressors.inputs.in_plane_angle`), so what a later stage sees is
the crop turned by θ_true - θ_estimated. The thesis shows three distributions per
data set: θ of the ground truth, and the residual after the initial stage and after
the first refinement stage (its rotation errors: 5.9 and 4.4° on ICVL, 8.0 and 6.1 on
NYU, 10.9 and 9.2 on MSHD). Here, on held-out frames cropped where the pipeline crops
(``--center``, default the refined centre):

* ``ground truth`` — θ of the labels;
* ``HierCNN initial`` / ``HierCNN refined`` — the residual after the palm's initial
  stage and after its refinement stage (K₀ = 1);
* ``Holi_SA initial`` / ``Holi_SA refined`` — the same for the holistic cascade, θ of
  its whole-pose estimates;
* ``Holi_Derot classifier`` — the residual after Holi_Derot's rotation classifier.

``--view ego`` reads egocentric test frames and the egocentric twins of the three
models (``cnn-ego``, ``cnn-holi-sa-ego``, ``cnn-holi-derot-ego``). A model that is not
shipped is left out with a note. Writes
``OUT/fig4_12_rotation.png`` (histograms, degrees), ``OUT/fig4_12_rotation.json`` (mean
absolute and median residual per stage) and ``OUT/fig4_12_rotation.md``, atomically.

    python benchmarks/fig4_12_rotation.py --frames 200 --out runs/chapter4
    python benchmarks/fig4_12_rotation.py --view ego --frames 200 --out runs/chapter4-ego
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

from handsearch.data.shards import atomic_write_bytes
from handsearch.data.sources import load_frames
from handsearch.localize.centers import resolve_center
from handsearch.regressors.cnn import theta_of
from handsearch.regressors.holistic_cascade import HoliDerot, HoliSA, wrap_angle
from handsearch.regressors.inputs import CropBatch, in_plane_angle
from handsearch.regressors.zoo import default_model_path, load_regressor
from handsearch.report.canvas import new_figure
from handsearch.report.frames import save_figure
from handsearch.report.styles import line_style

__all__ = ["main", "stage_angles"]


def _palm_pose(palm: torch.Tensor) -> torch.Tensor:
    """Poses ``(B, 21, 3)`` with the palm joints ``(B, 6, 3)`` in place (θ reads 0 and 3)."""
    pose = torch.zeros(palm.shape[0], 21, 3, dtype=palm.dtype)
    pose[:, :6] = palm
    return pose


@torch.no_grad()
def stage_angles(batch: CropBatch, view: str = "third") -> tuple[dict[str, np.ndarray], list[str]]:
    """θ (rad) per frame for the labels and each stage of the shipped models; notes.

    ``view`` picks the models: the third-person ones, or (``ego``) their egocentric twins.
    """
    suffix = "-ego" if view == "ego" else ""
    out = {"ground truth": in_plane_angle(batch.joints.astype(np.float64))}
    notes = []
    x = torch.from_numpy(np.ascontiguousarray(batch.images, dtype=np.float32))[:, None]
    hier = load_regressor(f"cnn{suffix}")
    initial, refined = hier.net_.palm_forward(x)
    out["HierCNN initial"] = theta_of(_palm_pose(initial)).numpy()
    out["HierCNN refined"] = theta_of(_palm_pose(refined)).numpy()
    for name, kind in ((f"cnn-holi-sa{suffix}", HoliSA), (f"cnn-holi-derot{suffix}", HoliDerot)):
        if not default_model_path(name).is_file():
            notes.append(f"{name}: no shipped model (train it first); left out")
            continue
        model = load_regressor(name)
        if kind is HoliSA:
            first, second = model.net_(x)
            out["Holi_SA initial"] = theta_of(first).numpy()
            out["Holi_SA refined"] = theta_of(second).numpy()
        else:
            out["Holi_Derot classifier"] = model.predict_angle(batch)
    return out, notes


def _residual_deg(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    diff = wrap_angle(torch.from_numpy(np.asarray(truth - estimate, dtype=np.float64)))
    return np.degrees(diff.numpy())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--view",
        choices=("third", "ego"),
        default="third",
        help="the models' view: third-person, or their egocentric twins",
    )
    parser.add_argument("--data", default=None, help="data spec (default: synthetic:VIEW:test)")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--center", default="refined")
    parser.add_argument("--out", default="runs/chapter4")
    args = parser.parse_args(argv)
    args.data = args.data or f"synthetic:{args.view}:test"
    frames = list(load_frames(args.data, args.frames))
    centers = resolve_center(args.center).centers(frames, range(len(frames)))
    batch = CropBatch.from_frames(frames, centers=centers)
    angles, notes = stage_angles(batch, args.view)
    truth = angles["ground truth"]
    series = {"ground truth": np.degrees(truth)}
    stats = {}
    for name, theta in angles.items():
        if name == "ground truth":
            continue
        residual = _residual_deg(truth, theta)
        series[name] = residual
        stats[name] = {"mean_abs_deg": round(float(np.abs(residual).mean()), 2),
                       "median_abs_deg": round(float(np.median(np.abs(residual))), 2),
                       "over_30_deg": round(float((np.abs(residual) > 30).mean()), 3)}  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig = new_figure(figsize=(7, 4))
    ax = fig.add_subplot(1, 1, 1)
    bins = np.linspace(-180, 180, 73)
    for i, (name, values) in enumerate(series.items()):
        hist, _ = np.histogram(values, bins=bins)
        centres = (bins[:-1] + bins[1:]) / 2
        ax.plot(centres, hist / max(1, len(values)), label=name, **line_style(i, len(centres)))
    ax.set_xlabel("in-plane rotation (degrees): of the labels, or left after the stage")
    ax.set_ylabel("fraction of frames per 5°")
    ax.set_title(f"Fig. 4.12: in-plane rotation by stage, {len(frames)} frames of {args.data}")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, out / "fig4_12_rotation.png")
    report = {"data": args.data, "view": args.view, "frames": len(frames), "center": args.center,
              "ground_truth_abs_deg_mean": round(float(np.abs(np.degrees(truth)).mean()), 2),
              "stages": stats, "notes": notes}  # fmt: skip
    text = json.dumps(report, indent=2) + "\n"
    atomic_write_bytes(out / "fig4_12_rotation.json", text.encode())
    lines = [f"# Fig. 4.12: in-plane rotation left after each stage ({len(frames)} frames of "
             f"`{args.data}`, centre {args.center})", "",
             f"|θ| of the labels: mean {report['ground_truth_abs_deg_mean']}°.", "",
             "| stage | mean abs residual (°) | median (°) | frames > 30° |",
             "|---|---:|---:|---:|"]  # fmt: skip
    for name, s in stats.items():
        lines.append(f"| {name} | {s['mean_abs_deg']} | {s['median_abs_deg']} | "
                     f"{100 * s['over_30_deg']:.1f}% |")  # fmt: skip
    lines += ["", *[f"- {n}" for n in notes], "", "![Fig. 4.12](fig4_12_rotation.png)", ""]
    atomic_write_bytes(out / "fig4_12_rotation.md", "\n".join(lines).encode())
    print("\n".join(lines[:-2]))
    return 0 if math.isfinite(report["ground_truth_abs_deg_mean"]) else 1


if __name__ == "__main__":
    sys.exit(main())
