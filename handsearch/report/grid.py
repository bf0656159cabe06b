"""The grid's outputs: ``grid.csv``, ``report.md`` and the figures of Chapter 5.

* ``fig5_1_success.png`` — success curves of the Table 5.1 rows (Fig. 5.1);
* ``fig5_2_layers.png`` — mean error per layer of each row (Fig. 5.2);
* ``fig5_9_time.png`` — mean error against time per frame as N grows, for M = 1 and
  the other swept M (Fig. 5.9);
* ``fig5_10_mn.png`` — mean error against N for each M, forest and CNN proposals side
  by side (Fig. 5.10).

``report.md`` also checks the thesis' claims on the numbers in hand and says for each
whether it holds here.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure

from handsearch.data.shards import atomic_write_bytes
from handsearch.metrics import LAYER_NAMES, SuccessCurves
from handsearch.regressors.zoo import MODEL_DIR
from handsearch.report.canvas import new_figure
from handsearch.report.curves import plot_success_curves
from handsearch.report.frames import save_figure
from handsearch.report.styles import bar_style, line_style
from handsearch.search.grid import GridResult
from handsearch.search.variants import VARIANTS

__all__ = ["CLAIMS", "check_claims", "write_grid_report"]

COLUMNS = ("method", "decomposition", "regressor", "sampling", "optimizer", "N", "M",
           "mean_mm", "L0_mm", "L1_mm", "L2_mm", "L3_mm", "ms_per_frame", "frames")  # fmt: skip

#: (claim, better, worse): the thesis' claim holds when ``better`` has the lower mean error.
CLAIMS = (
    ("hierarchical beats holistic (CNN)", "HierCNN", "HolisticCNN"),
    ("hierarchical beats holistic (forest)", "HierForest", "HolisticForest"),
    ("sampling + silver energy beats the deterministic hierarchy (CNN, PSO)",
     "HS_CO_P", "HierCNN"),
    ("sampling + silver energy beats the deterministic hierarchy (CNN, naive)",
     "HS_CO_N", "HierCNN"),
    ("sampling + silver energy beats the deterministic hierarchy (forest, PSO)",
     "HS_FO_P", "HierForest"),
    ("sampling + silver energy beats the deterministic hierarchy (forest, naive)",
     "HS_FO_N", "HierForest"),
    ("PSO at least as good as naive at equal budget (CNN)", "HS_CO_P", "HS_CO_N"),
    ("PSO at least as good as naive at equal budget (forest)", "HS_FO_P", "HS_FO_N"),
    ("partial PSO with kinematic constraints beats the plain hierarchy (Ch. 4)",
     "Hybr_Hier_SA", "HierCNN"),
    ("Hier_SA beats the baseline Holi_SA (Ch. 4)", "HierCNN", "Holi_SA"),
    ("Hier_SA beats the baseline Holi_Derot (Ch. 4)", "HierCNN", "Holi_Derot"),
    ("spatial attention helps: Holi_SA beats Holi (Ch. 4)", "Holi_SA", "HolisticCNN"),
    ("spatial attention helps: Holi_SA beats Holi_Derot (Ch. 4)", "Holi_SA", "Holi_Derot"),
)  # fmt: skip


def _mean(r: GridResult) -> float:
    """A cell's mean joint error (mm) over its labelled joints, from its metrics."""
    return float(r.metrics["mean_error_mm"])


def _layers(r: GridResult) -> list[float]:
    """A cell's error per layer (mm; NaN for a layer without labelled joints)."""
    return [np.nan if x is None else float(x) for x in r.metrics["per_layer_mm"]]


def _curves(r: GridResult) -> SuccessCurves:
    """A cell's success curves, as its metrics stored them."""
    d = r.metrics["success"]
    keys = ("thresholds_mm", "joints_within", "frames_mean_within", "frames_max_within")
    return SuccessCurves(*(np.asarray(d[k], dtype=np.float64) for k in keys))


_OPTIMIZERS = {"naive": "Naive", "pso": "PSO", "cma": "CMA-ES", "cma-ref": "CMA-ES (cma package)",
               "rl": "RL policy"}  # fmt: skip


def _row(r: GridResult) -> dict[str, object]:
    spec = VARIANTS[r.cell.variant]
    layers = _layers(r)
    return {
        "method": r.cell.key,
        "decomposition": spec.decomposition,
        "regressor": spec.regressor_kind,
        "sampling": "yes" if spec.sampling else "no",
        "optimizer": _OPTIMIZERS.get(spec.optimizer, "-")
        + (" (bones, KC)" if spec.space == "bones" else ""),
        "N": r.cell.chains if spec.sampling else 1,
        "M": r.cell.samples if spec.sampling else 1,
        "mean_mm": round(_mean(r), 2),
        **{f"L{i}_mm": round(x, 2) for i, x in enumerate(layers)},
        "ms_per_frame": round(float(r.metrics["ms_per_frame"]), 1),
        "frames": int(r.errors.shape[0]),
    }


def check_claims(
    results: Sequence[GridResult],
) -> list[tuple[str, str, str, float, float, bool, float]]:
    """Each claim whose two variants are in ``results``:
    (claim, a, b, err_a, err_b, holds, se), ``se`` the paired standard error (mm) of the
    difference of the two means: both ran on the same frames, so the spread of the
    per-frame differences says how far the verdict is from the noise of the frames."""
    cells = {r.cell.key: r for r in results if not r.cell.sweep}
    out = []
    for claim, better, worse in CLAIMS:
        if better in cells and worse in cells:
            a, b = _mean(cells[better]), _mean(cells[worse])
            diff = cells[better].errors.mean(axis=1) - cells[worse].errors.mean(axis=1)
            se = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
            out.append((claim, better, worse, a, b, a <= b, se))
    return out


def _csv(rows: list[dict[str, object]]) -> bytes:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue().encode()


def _fig_layers(results: Sequence[GridResult]) -> Figure:
    fig = new_figure(figsize=(9, 4.2))
    ax = fig.subplots()
    width = 0.8 / max(1, len(results))
    x = np.arange(len(LAYER_NAMES))
    for i, r in enumerate(results):  # the colour of the method's line in Fig. 5.1
        ax.bar(x + (i - (len(results) - 1) / 2) * width, _layers(r), width, label=r.cell.key,
               **bar_style(i))  # fmt: skip
    ax.set_xticks(x, LAYER_NAMES)
    ax.set_ylabel("mean joint error (mm)")
    ax.set_title("Error per layer (Fig. 5.2)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def _sweep_series(sweep: Sequence[GridResult]) -> dict[tuple[str, int], list[GridResult]]:
    series: dict[tuple[str, int], list[GridResult]] = {}
    for r in sweep:
        series.setdefault((r.cell.variant, r.cell.samples), []).append(r)
    return {k: sorted(v, key=lambda r: r.cell.chains) for k, v in series.items()}


def _label(variant: str) -> str:
    return "CNN" if VARIANTS[variant].regressor.startswith("cnn") else "forest"


def _fig_time(sweep: Sequence[GridResult]) -> Figure:
    fig = new_figure(figsize=(6.5, 4.5))
    ax = fig.subplots()
    for i, ((variant, m), rs) in enumerate(_sweep_series(sweep).items()):
        ms = [r.metrics["ms_per_frame"] for r in rs]
        err = [_mean(r) for r in rs]
        ax.plot(ms, err, label=f"{_label(variant)}, M={m}", **line_style(i))
        for r, t, e in zip(rs, ms, err):
            ax.annotate(f"N={r.cell.chains}", (t, e), fontsize=6, xytext=(3, 3),
                        textcoords="offset points")  # fmt: skip
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("time per frame (ms, one worker)")
    ax.set_ylabel("mean joint error (mm)")
    ax.set_title("Accuracy against time as N grows (Fig. 5.9)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _fig_mn(sweep: Sequence[GridResult]) -> Figure:
    variants = sorted({r.cell.variant for r in sweep}, key=_label, reverse=True)
    fig = new_figure(figsize=(5.5 * len(variants), 4.2))
    axes = fig.subplots(1, len(variants), sharey=True, squeeze=False)
    series = _sweep_series(sweep)
    for ax, variant in zip(axes[0], variants):
        ours = [(m, rs) for (v, m), rs in series.items() if v == variant]
        for i, (m, rs) in enumerate(ours):
            ax.plot([r.cell.chains for r in rs], [_mean(r) for r in rs], label=f"M={m}",
                    **line_style(i))  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlabel("chains N")
        ax.set_title(f"{_label(variant)} proposals ({variant})")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    axes[0, 0].set_ylabel("mean joint error (mm)")
    fig.suptitle("Mean error over M and N (Fig. 5.10)")
    fig.tight_layout()
    return fig


def _model_label(path: str) -> str:
    """A model file as the report names it: a shipped model by its name, others by path."""
    file = Path(path)
    if file.resolve().parent == MODEL_DIR:
        return f"the shipped `{file.name.split('.')[0]}`"
    return f"`{path}`"


def _markdown(
    rows: list[dict[str, object]], claims, data: str, figures: list[str],
    models: dict[str, str] | None = None,
) -> str:  # fmt: skip
    lines = [
        "# handsearch grid",
        "",
        f"Data: `{data}`, {rows[0]['frames'] if rows else 0} frames. Mean joint error (mm) over"
        " all 21 joints; ms per frame is one worker's time.",
        "",
    ]
    if models:
        lines += [
            "Model files in place of the shipped ones (`--model`): "
            + ", ".join(f"`{k}` ← {_model_label(v)}" for k, v in sorted(models.items()))
            + ".",
            "",
        ]
    lines += [
        "| method | decomposition | regressor | sampling | optimizer | N | M | mean | L0 | L1 "
        "| L2 | L3 | ms/frame |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['method']} | {r['decomposition']} | {r['regressor']} | {r['sampling']} "
            f"| {r['optimizer']} | {r['N']} | {r['M']} | {r['mean_mm']:.1f} | {r['L0_mm']:.1f} "
            f"| {r['L1_mm']:.1f} | {r['L2_mm']:.1f} | {r['L3_mm']:.1f} | {r['ms_per_frame']:.1f} |"
        )
    if claims:
        lines += ["", "## The thesis' claims on these numbers", ""]
        for claim, a, b, ea, eb, holds, se in claims:
            verdict = "holds" if holds else "**does not hold**"
            lines.append(f"- {claim}: {a} {ea:.1f} mm vs {b} {eb:.1f} mm — {verdict} "
                         f"(difference {ea - eb:+.1f} ± {se:.1f} mm, paired s.e. over "
                         "frames)")  # fmt: skip
    if figures:
        lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _selection(results: Sequence[GridResult]) -> str:
    """The selection gap of every cell that recorded one: proposals or selection?"""
    rows = [r for r in results if "selection_mm" in r.metrics]
    if not rows:
        return ""
    lines = [
        "",
        "## Proposals or selection? (mm; `handsearch.metrics.selection`)",
        "",
        "| method | answer | golden pick | best chain | median chain | best fingers "
        "| best joints |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        gap = r.metrics["selection_mm"]
        lines.append(f"| {r.cell.key} | " + " | ".join(f"{gap[k]:.1f}" for k in (
            "answer", "pick", "best_chain", "median_chain", "best_fingers", "best_joints"))
            + " |")  # fmt: skip
    return "\n".join(lines) + "\n"


def write_grid_report(results: Sequence[GridResult], out: str | Path, data: str) -> list[Path]:
    """``grid.csv``, ``report.md`` and the figures into ``out``; returns the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = [r for r in results if not r.cell.sweep]
    sweep = [r for r in results if r.cell.sweep]
    rows = [_row(r) for r in results]
    written = [out / "grid.csv"]
    atomic_write_bytes(written[0], _csv(rows))
    figures: list[str] = []
    if table:
        curves = [(r.cell.key, _curves(r)) for r in table]
        save_figure(plot_success_curves(curves, title="Success rates (Fig. 5.1)"),
                    out / "fig5_1_success.png")  # fmt: skip
        save_figure(_fig_layers(table), out / "fig5_2_layers.png")
        figures += ["fig5_1_success.png", "fig5_2_layers.png"]
    if sweep:
        save_figure(_fig_time(sweep), out / "fig5_9_time.png")
        save_figure(_fig_mn(sweep), out / "fig5_10_mn.png")
        figures += ["fig5_9_time.png", "fig5_10_mn.png"]
    models = {r.metrics["config"]["regressor"]: r.metrics["config"]["model"] for r in results
              if "model" in r.metrics.get("config", {})}  # fmt: skip
    text = _markdown(rows, check_claims(results), data, figures, models) + _selection(table)
    atomic_write_bytes(out / "report.md", text.encode())
    return written + [out / "report.md"] + [out / f for f in figures]
