"""Robustness: the pipeline's error when one factor of the synthetic data changes at a time.

The shipped models train on the realistic generator
(``SyntheticConfig.realistic``: forearm 0-300 mm, per-bone hand shape, a real-sensor
preset per frame, a background plane in 30 % of the frames). This report measures how
the error of the named variants (default HierCNN, HS_CO_P, HS_FO_P) moves when ONE
factor of held-out frames leaves that mixture — so that a regression in, say, long
forearms or one sensor shows on its own rather than averaged into the test set's mean.

Each factor level is ``SyntheticConfig.realistic("third")`` with one field changed
(``view``: the view itself), frames of the test seed (7; the models trained on seed 1):

* ``plain`` — the reference row: the segmented hand of ``synthetic:third:test:plain``
  (no forearm, the legacy sensor, no background, one global scale);
* ``forearm`` — ``none`` (visible length 0 mm), ``forearm`` (0-300 mm, the training
  range), ``long`` (200-300 mm);
* ``shape`` — ``inside`` (the training ``ShapeModel()``), ``smaller`` and ``larger``:
  hands *outside* the training range, meaning the size (palm length, which scales
  every bone and thickness) drawn entirely outside the training 0.85-1.2 — 0.70-0.85
  or 1.2-1.3 — and the independent proportions (palm aspect, finger and bone lengths,
  overall and per-joint thickness) from ranges 1.5 times as wide as in training, so
  that they too reach beyond it (:data:`OUTSIDE_PROPORTIONS`);
* ``sensor`` — one level per preset of ``handsearch.names.SENSOR_PRESETS``, that
  sensor on every frame;
* ``background`` — ``none`` or ``always`` (a plane behind the hand in every frame);
* ``view`` — ``third`` or ``ego`` (the realistic recipe of each view).

Frame *i* of every level is drawn from the same generator (``default_rng([seed, i])``)
and every level makes the same draws, so the levels of a factor show the same
articulations, and those of ``forearm``, ``sensor`` and ``background`` the same hands
at the same places (``shape`` and ``view`` change the hand's size or rotation, and so
where it is placed). Levels with the same settings (``forearm``, ``inside`` and
``third`` are the realistic recipe itself) run once and are reported under each name.
Each variant runs through the library's pipeline as ``handsearch run --variant V
--center C`` does (``build``, ``run_pipeline``, ``summarize_run``; N = 100, M = 150,
4 frames per call, search seed ``--search-seed``); frames without a hand are skipped
and counted. Errors are mean joint errors (mm) over all 21 joints.

Writes ``OUT/robustness.csv`` (one row per factor level and variant: frames, skipped,
mean and per-layer error, fraction of joints within 20 mm, and ``ms_per_frame``, the
steady state after each run's first batch, for orientation only),
``OUT/robustness.json`` (the same rows, with each level's generator recipe),
``OUT/robustness.md`` (one row per factor level, one column per variant) and
``OUT/robustness.png`` (error per factor level, a bar per variant), atomically.

    python benchmarks/eval_robustness.py --frames 100 --center refined --out runs/robustness
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from tqdm import tqdm

from handsearch.data.builtin import SPLITS, recipe_config
from handsearch.data.scene import ArmModel, BackgroundModel
from handsearch.data.shards import atomic_write_bytes
from handsearch.data.synthetic import SyntheticConfig, generate_frames, synthesis_recipe
from handsearch.hand.shape import ShapeModel
from handsearch.localize.centers import CENTER_CHOICES
from handsearch.names import DEFAULT_CENTER, SENSOR_PRESETS
from handsearch.report.canvas import new_figure
from handsearch.report.frames import save_figure
from handsearch.report.styles import bar_style
from handsearch.search.run import run_pipeline, summarize_run
from handsearch.search.variants import VARIANTS, build

DEFAULT_VARIANTS = ("HierCNN", "HS_CO_P", "HS_FO_P")
BASE_VIEW = "third"
TEST_SEED = SPLITS["test"][0]
BATCH = 4  # frames per pipeline call, as handsearch run's default
FILES = ("robustness.csv", "robustness.json", "robustness.md", "robustness.png")
COLUMNS = ("factor", "level", "description", "variant", "frames", "skipped", "mean_error_mm",
           "L0_mm", "L1_mm", "L2_mm", "L3_mm", "within_20mm", "ms_per_frame")  # fmt: skip

#: The proportions of a hand shape outside the training range: each range 1.5 times as
#: wide as ShapeModel()'s, about the same centre.
OUTSIDE_PROPORTIONS: dict[str, Any] = {
    "palm_aspect": (0.82, 1.18),
    "finger": 0.15,
    "bone": 0.09,
    "thickness": (0.775, 1.225),
    "joint_thickness": 0.09,
}


@dataclass(frozen=True)
class Level:
    """One held-out set: a factor, the level's name, what it is, and its generator settings."""

    factor: str
    level: str
    description: str
    config: SyntheticConfig


def _realistic(**changed: Any) -> SyntheticConfig:
    return SyntheticConfig.realistic(BASE_VIEW, **changed)


def factor_levels() -> dict[str, tuple[Level, ...]]:
    """Every factor and its levels, in report order (the module docstring says what each is)."""
    levels: dict[str, list[tuple[str, str, SyntheticConfig]]] = {
        "plain": [("plain", "segmented hand (synthetic:third:test:plain)",
                   recipe_config(BASE_VIEW, "plain"))],
        "forearm": [
            ("none", "no forearm (visible length 0 mm)", _realistic(arm=ArmModel((0.0, 0.0)))),
            ("forearm", "forearm 0-300 mm (training range)", _realistic(arm=ArmModel())),
            ("long", "long forearm 200-300 mm", _realistic(arm=ArmModel((200.0, 300.0)))),
        ],
        "shape": [
            ("inside", "hand shapes of the training range", _realistic(shape=ShapeModel())),
            ("smaller", "smaller hands: size 0.70-0.85, wider proportions",
             _realistic(shape=ShapeModel(size=(0.70, 0.85), **OUTSIDE_PROPORTIONS))),
            ("larger", "larger hands: size 1.2-1.3, wider proportions",
             _realistic(shape=ShapeModel(size=(1.2, 1.3), **OUTSIDE_PROPORTIONS))),
        ],
        "sensor": [(name, f"sensor {name} on every frame", _realistic(sensor=name))
                   for name in SENSOR_PRESETS],
        "background": [
            ("none", "no background", _realistic(background=None)),
            ("always", "background plane in every frame",
             _realistic(background=BackgroundModel(probability=1.0))),
        ],
        "view": [
            ("third", "third person (realistic)", recipe_config("third")),
            ("ego", "egocentric (realistic)", recipe_config("ego")),
        ],
    }  # fmt: skip
    return {f: tuple(Level(f, *entry) for entry in entries) for f, entries in levels.items()}


FACTORS: tuple[str, ...] = tuple(factor_levels())


def choose(text: str | Sequence[str], known: Sequence[str], kind: str) -> list[str]:
    """Names from a comma-separated list (or a sequence), each one of ``known``, none twice.

    An empty list, an unknown name or a repeated one is a ValueError naming it (a ``kind``).
    """
    names = [n.strip() for n in text.split(",")] if isinstance(text, str) else list(text)
    if not names or any(not n for n in names):
        raise ValueError(f"expected a comma-separated list of {kind} names, got {text!r}")
    for name in names:
        if name not in known:
            raise ValueError(f"unknown {kind} {name!r}; known {kind}s: {', '.join(known)}")
        if names.count(name) > 1:
            raise ValueError(f"{kind} {name!r} is given twice")
    return names


def _at_least(low: int) -> Callable[[str], int]:
    """A parser of whole numbers >= ``low`` that raises ValueError naming the value."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"expected a whole number >= {low}, got {text!r}") from None
        if value < low:
            raise ValueError(f"expected a whole number >= {low}, got {value}")
        return value

    return parse


def _argument(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type from a parser that raises ValueError (argparse shows its message)."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line (bad values exit 2 with argparse's one-line error naming the flag)."""
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--frames", type=_argument(_at_least(1)), default=100, help="frames per factor level"
    )
    parser.add_argument(
        "--variants",
        default=",".join(DEFAULT_VARIANTS),
        type=_argument(lambda t: choose(t, list(VARIANTS), "variant")),
        help="comma-separated variant names (handsearch.search.VARIANTS)",
    )
    parser.add_argument(
        "--factors",
        default=",".join(FACTORS),
        type=_argument(lambda t: choose(t, FACTORS, "factor")),
        help=f"comma-separated factors, of {', '.join(FACTORS)}",
    )
    parser.add_argument(
        "--seed",
        type=_argument(_at_least(0)),
        default=TEST_SEED,
        help="seed of the frames (the test seed; the models trained on 1)",
    )
    parser.add_argument(
        "--search-seed",
        type=_argument(_at_least(0)),
        default=0,
        help="seed of the search (handsearch run --seed)",
    )
    parser.add_argument(
        "--center",
        choices=CENTER_CHOICES,
        default=DEFAULT_CENTER,
        help="hand centre of each crop, as handsearch run --center",
    )
    parser.add_argument("--out", default="runs/robustness", help="output directory")
    return parser.parse_args(argv)  # string defaults go through their type too


def _row(level: Level, variant: str, metrics: dict[str, Any] | None, count: int) -> dict:
    """One CSV row; ``metrics`` None when every frame was skipped (errors NaN)."""
    row: dict[str, Any] = {"factor": level.factor, "level": level.level,
                           "description": level.description, "variant": variant}  # fmt: skip
    if metrics is None:
        nan = float("nan")
        return {**row, "frames": 0, "skipped": count, "mean_error_mm": nan,
                **{f"L{i}_mm": nan for i in range(4)}, "within_20mm": nan,
                "ms_per_frame": nan}  # fmt: skip
    layers = [float("nan") if x is None else round(x, 2) for x in metrics["per_layer_mm"]]
    return {**row, "frames": metrics["frames"], "skipped": len(metrics["skipped_frames"]),
            "mean_error_mm": round(metrics["mean_error_mm"], 2),
            **{f"L{i}_mm": x for i, x in enumerate(layers)},
            "within_20mm": round(metrics["within_mm"]["20"], 4),
            "ms_per_frame": round(metrics["ms_per_frame"], 1)}  # fmt: skip


def evaluate(
    factors: Sequence[str],
    variants: Sequence[str],
    frames: int,
    *,
    seed: int = TEST_SEED,
    search_seed: int = 0,
    center: str = DEFAULT_CENTER,
    progress: bool = True,
) -> dict[str, Any]:
    """Run every level of ``factors`` with every variant; the report as a JSON-ready dict.

    Unknown factor or variant names are a ValueError naming them; a level whose frames
    are all skipped (no hand found) gets NaN errors and a warning.
    """
    factors = choose(factors, FACTORS, "factor")
    variants = choose(variants, list(VARIANTS), "variant")
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    table = factor_levels()
    levels = [lv for f in factors for lv in table[f]]
    pipelines: dict[str, Any] = {}
    done: dict[tuple[str, str], dict[str, Any] | None] = {}  # (recipe, variant) -> metrics
    rows: list[dict[str, Any]] = []
    recipes: dict[str, dict[str, Any]] = {}
    bar = tqdm(total=len(levels) * len(variants), unit="cell", disable=not progress,
               file=sys.stderr)  # fmt: skip
    with bar:
        for level in levels:
            recipe = synthesis_recipe(level.config, seed)
            key = json.dumps(recipe, sort_keys=True)
            recipes[f"{level.factor}/{level.level}"] = recipe
            data = None
            for variant in variants:
                bar.set_description(f"{level.factor}={level.level} {variant}")
                if (key, variant) not in done:
                    if data is None:
                        data = list(generate_frames(frames, level.config, seed))
                    if variant not in pipelines:
                        pipelines[variant] = build(variant, center=center)
                    pipeline, spec = pipelines[variant]
                    result = run_pipeline(pipeline, data, frames, seed=search_seed, batch=BATCH)
                    metrics = None
                    if result.estimated:
                        config = {"factor": level.factor, "level": level.level, "seed": seed,
                                  "search_seed": search_seed, "center": center}  # fmt: skip
                        metrics = summarize_run(data, result.estimates, result.seconds, spec,
                                                config, fps=result.fps)  # fmt: skip
                    else:
                        tqdm.write(f"eval_robustness: warning: {level.factor}={level.level}: "
                                   f"every one of the {frames} frames was skipped (no hand "
                                   "found); its errors are NaN", file=sys.stderr)  # fmt: skip
                    done[key, variant] = metrics
                rows.append(_row(level, variant, done[key, variant], frames))
                bar.update()
    return {"benchmark": "robustness", "frames": frames, "seed": seed,
            "search_seed": search_seed, "center": center, "view": BASE_VIEW,
            "variants": list(variants), "factors": list(factors), "rows": rows,
            "recipes": recipes}  # fmt: skip


def _csv(rows: Sequence[dict[str, Any]]) -> bytes:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue().encode()


def _by_level(report: dict[str, Any]) -> list[tuple[str, str, str, dict[str, dict]]]:
    """(factor, level, description, {variant: row}) in report order."""
    table: dict[tuple[str, str], tuple[str, dict[str, dict]]] = {}
    for row in report["rows"]:
        entry = table.setdefault((row["factor"], row["level"]), (row["description"], {}))
        entry[1][row["variant"]] = row
    return [(f, lv, d, cells) for (f, lv), (d, cells) in table.items()]


def markdown(report: dict[str, Any]) -> str:
    """The report as a markdown table: one row per factor level, one column per variant."""
    variants = report["variants"]
    lines = [
        "# Robustness: mean joint error (mm) when one factor of the data changes",
        "",
        f"{report['frames']} frames per level, seed {report['seed']} (held out), "
        f"`--center {report['center']}`, search seed {report['search_seed']}; each level is "
        f'`SyntheticConfig.realistic("{report["view"]}")` with one field changed '
        "(`benchmarks/eval_robustness.py`). A cell says how many frames were skipped "
        "(no hand found), if any.",
        "",
        "| factor | level | data | " + " | ".join(variants) + " |",
        "|---|---|---|" + "---:|" * len(variants),
    ]
    for factor, level, description, cells in _by_level(report):
        values = []
        for v in variants:
            row = cells[v]
            text = "n/a" if math.isnan(row["mean_error_mm"]) else f"{row['mean_error_mm']:.1f}"
            values.append(text + (f" ({row['skipped']} skipped)" if row["skipped"] else ""))
        lines.append(f"| {factor} | {level} | {description} | " + " | ".join(values) + " |")
    return "\n".join(lines) + "\n"


def _pack(counts: Sequence[int], width: int) -> list[list[int]]:
    """Panel indices in rows of at most ``width`` levels (a wider panel gets a row of its own)."""
    rows: list[list[int]] = [[]]
    for i, n in enumerate(counts):
        if rows[-1] and sum(counts[j] for j in rows[-1]) + n > width:
            rows.append([])
        rows[-1].append(i)
    return rows


def figure(report: dict[str, Any], row_levels: int = 9) -> Figure:
    """Error per factor level: a panel per factor, a bar per variant (the grid's colours).

    Panels are as wide as their number of levels, packed in rows of ``row_levels``
    levels, all on one error scale.
    """
    variants, table = report["variants"], _by_level(report)
    factors = list(dict.fromkeys(f for f, *_ in table))
    counts = [sum(1 for f, *_ in table if f == factor) for factor in factors]
    rows = _pack(counts, row_levels)
    columns = max(sum(counts[i] for i in row) for row in rows)
    column_in = 0.35 + 0.25 * len(variants)
    fig = new_figure(figsize=(1.2 + column_in * columns, 0.8 + 3.0 * len(rows)))
    grid = fig.add_gridspec(len(rows), columns)
    width = 0.8 / len(variants)
    axes = []
    for r, row in enumerate(rows):
        start = 0
        for i in row:
            share = axes[0] if axes else None
            ax = fig.add_subplot(grid[r, start : start + counts[i]], sharey=share)
            start += counts[i]
            axes.append(ax)
            ours = [(level, cells) for f, level, _, cells in table if f == factors[i]]
            x = np.arange(len(ours))
            for k, v in enumerate(variants):
                ax.bar(x + (k - (len(variants) - 1) / 2) * width,
                       [cells[v]["mean_error_mm"] for _, cells in ours], width,
                       label=v, **bar_style(k))  # fmt: skip
            ax.set_xticks(x, [level for level, _ in ours], rotation=25, ha="right", fontsize=8)
            ax.set_title(factors[i], fontsize=10)
            ax.grid(axis="y", alpha=0.3)
            if ax is axes[0] or i == row[0]:
                ax.set_ylabel("mean joint error (mm)")
            else:
                ax.tick_params(labelleft=False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0),
               ncol=len(variants), fontsize=8, frameon=False)  # fmt: skip
    fig.suptitle(f"Robustness: one factor at a time ({report['frames']} frames per level, "
                 f"--center {report['center']})", fontsize=11)  # fmt: skip
    fig.tight_layout()
    return fig


def to_json(report: dict[str, Any], indent: int | None = None) -> str:
    """The report as strict JSON: a NaN (a level whose frames were all skipped) as null."""

    def clean(value: Any) -> Any:
        if isinstance(value, float) and math.isnan(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(report), indent=indent, allow_nan=False)


def write_report(report: dict[str, Any], out: str | Path) -> list[Path]:
    """The four files of the report in ``out`` (created if needed), each written atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / name for name in FILES]
    atomic_write_bytes(paths[0], _csv(report["rows"]))
    atomic_write_bytes(paths[1], (to_json(report, indent=2) + "\n").encode())
    atomic_write_bytes(paths[2], markdown(report).encode())
    save_figure(figure(report), paths[3])
    return paths


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the report from a command line; returns the report (also written to ``--out``)."""
    args = parse_args(argv)
    report = evaluate(args.factors, args.variants, args.frames, seed=args.seed,
                      search_seed=args.search_seed, center=args.center)  # fmt: skip
    paths = write_report(report, args.out)
    if args.json:
        print(to_json(report))
    else:
        print(markdown(report))
        print(f"wrote {', '.join(str(p) for p in paths)}")
    return report


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError, RuntimeError) as exc:
        sys.exit(f"eval_robustness: error: {exc}")
