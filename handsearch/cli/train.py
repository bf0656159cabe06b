"""``handsearch train``: a regressor, or (``rl``) a PPO policy for the rl optimizer."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from handsearch.cli.centers import center_source
from handsearch.cli.checks import data_spec
from handsearch.cli.common import UsageError, check_out_file
from handsearch.cli.parsers.train import (
    FOREST_AUGMENT,
    FORESTS,
    HIER_TRAINED,
    LOCALIZER_FRAMES,
    NORM_TRAINED,
    RL_FRAMES,
    TRAIN_FRAMES,
    VERIFIER_FRAMES,
    WIDTH_TRAINED,
)
from handsearch.data.sources import load_frames
from handsearch.localize.training import LocalizerConfig, run_localizer_training
from handsearch.names import DEFAULT_CENTER, WARM_STARTED, training_view
from handsearch.regressors.train_job import FINETUNED, run_training
from handsearch.rl.train import check_env_options, train_ppo

__all__ = ["train_command"]


def _data_frames(args: argparse.Namespace, default: int) -> int:
    """``--frames`` against ``--data``: all of it up to ``default`` unless given (0: all)."""
    if args.data is None:
        return default if args.frames is None else args.frames
    data_spec("train", args.data)
    if args.frames == 0:
        return 0
    return len(load_frames(args.data, args.frames, default=default))


def _train_rl(args: argparse.Namespace) -> int:
    if args.frames == 0:
        raise UsageError("handsearch train rl: --frames must be >= 1")
    frames = _data_frames(args, RL_FRAMES)
    data = args.data or "synthetic:third:train"
    reward = None if args.reward is None else _reward_option(args.reward)
    if not np.isfinite(args.log_std) or not -20 <= args.log_std <= 2:
        raise UsageError(f"handsearch train rl: --log-std must be in -20..2, got {args.log_std}")
    if args.discrete and args.action not in (None, "absolute"):
        raise UsageError("handsearch train rl: --discrete picks a proposal; it has no --action "
                         f"{args.action}")  # fmt: skip
    if args.discrete and args.algo == "sac":
        raise UsageError("handsearch train rl: --algo sac acts in continuous spaces; --discrete "
                         "needs ppo or a2c")  # fmt: skip
    if args.algo == "bc":
        return _train_bc(args, data, frames, reward)
    try:
        action, reward = check_env_options(args.env, args.action, reward, args.discrete)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"handsearch train rl: {exc}") from None
    result = train_ppo(
        args.out, env=args.env, timesteps=args.timesteps, regressor=args.proposals,
        samples=args.samples, discrete=args.discrete, data=data, frames=frames,
        seed=args.seed, progress=not args.quiet, algo=args.algo, action=action,
        reward=reward, n_envs=args.envs, eval_frames=args.eval_frames,
        eval_every=args.eval_every, log_std_init=args.log_std,
        search_samples=args.search_samples, share_features=not args.separate_features,
        **({} if args.learning_rate is None else {"learning_rate": args.learning_rate}),
    )  # fmt: skip
    last = np.mean(result.returns[-50:]) if result.returns else float("nan")
    curve = Path(args.out).with_suffix(".curve.png")
    refs = ", ".join(f"{k} {v.error_mm:.1f}" for k, v in result.references.items())
    print(f"wrote {args.out}, {curve} and its .csv; {len(result.returns)} episodes, mean return "
          f"of the last 50: {last:.3f}; held-out error {result.curve[0][2]:.1f} -> "
          f"{result.curve[-1][2]:.1f} mm ({refs})")  # fmt: skip
    return 0


def _train_bc(args: argparse.Namespace, data: str, frames: int, reward: object) -> int:
    """``train rl --algo bc``: a residual policy fitted to the oracle's actions."""
    from handsearch.rl.imitate import train_imitation

    for given, why in ((args.env != "HierarchicalPose-v0", f"--env {args.env}"),
                       (args.discrete, "--discrete"),
                       (args.action not in (None, "residual"), f"--action {args.action}"),
                       (reward not in (None, "error"), f"--reward {args.reward}")):  # fmt: skip
        if given:
            raise UsageError(f"handsearch train rl --algo bc: imitates the oracle's residual "
                             f"actions on HierarchicalPose-v0; {why} is not that")  # fmt: skip
    try:
        result = train_imitation(
            args.out, regressor=args.proposals, samples=args.samples, data=data, frames=frames,
            steps=args.timesteps, epochs=args.epochs, n_envs=args.envs, seed=args.seed,
            log_std=args.log_std, eval_frames=args.eval_frames, progress=not args.quiet,
            **({} if args.learning_rate is None else {"learning_rate": args.learning_rate}),
        )  # fmt: skip
    except ValueError as exc:
        raise UsageError(f"handsearch train rl --algo bc: {exc}") from None
    curve = Path(args.out).with_suffix(".curve.png")
    refs = ", ".join(f"{k} {v.error_mm:.1f}" for k, v in result.references.items())
    meta = result.policy.meta
    print(f"wrote {args.out}, {curve} and its .csv; {meta['timesteps']} oracle steps on "
          f"{frames - meta['skipped_frames']} frames ({meta['skipped_frames']} without a hand "
          f"found), final loss {result.losses[-1][1]:.4f}; held-out error "
          f"{result.curve[0][2]:.1f} -> {result.curve[-1][2]:.1f} mm ({refs})")  # fmt: skip
    return 0


def _reward_option(text: str) -> str | dict[str, float]:
    """``--reward``: a name, or ``term=weight`` pairs; a weight that is no number is
    refused with the term named (the names and terms are checked against --env after)."""
    if "=" not in text:
        return text
    value: dict[str, float] = {}
    for part in text.split(","):
        term, _, weight = part.partition("=")
        try:
            value[term.strip()] = float(weight)
        except ValueError:
            raise UsageError(f"--reward: weight of {term.strip()!r} is not a number: "
                             f"{weight!r}") from None  # fmt: skip
    return value


def _default_data(regressor: str) -> str:
    """The training data of a regressor without --data (as :func:`run_training` picks it)."""
    return f"synthetic:{training_view(regressor)}:train"


def _density_options(args: argparse.Namespace) -> dict:
    """Constructor options of sgn/mdn/hmdn from the train flags (none for the others)."""
    if args.regressor in ("mdn", "hmdn"):
        options = {"components": args.components}
        return {**options, "loss": args.loss} if args.regressor == "hmdn" else options
    return {}


def _cnn_options(args: argparse.Namespace) -> dict:
    """HierCNN's --norm and --width, when given (a localizer run never gets here)."""
    return {k: getattr(args, k) for k in ("norm", "width") if hasattr(args, k)}


def _forest_options(args: argparse.Namespace) -> dict:
    """Constructor options of the forests from the train flags (none for the others)."""
    if args.regressor not in FORESTS:
        return {}
    options = {"augment": FOREST_AUGMENT if args.augment is None else args.augment}
    for flag in ("trees", "depth", "min_leaf"):
        if getattr(args, flag) is not None:
            options[flag] = getattr(args, flag)
    return options


def _localizer_config(args: argparse.Namespace) -> LocalizerConfig:
    """The refiner's training options: --epochs, and the network flags that were given."""
    flags = ("width", "blocks", "norm")
    given = {k: getattr(args, k) for k in flags if hasattr(args, k)}
    if args.fine_of is not None:
        return LocalizerConfig.fine_stage(epochs=args.epochs, **given)
    return LocalizerConfig(epochs=args.epochs, **given)


def _check_fine_of(path: str) -> None:
    """``--fine-of`` must be a localizer file without a fine stage of its own."""
    from handsearch.localize import CenterRefiner

    try:
        base = CenterRefiner.load(path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"handsearch train localizer: --fine-of: {exc}") from None
    if base.fine is not None:
        raise UsageError(f"handsearch train localizer: --fine-of {path} already has a fine "
                         "stage; give its first stage's file")  # fmt: skip


def _bars(args: argparse.Namespace, frames: int, data: str, train: str) -> tuple[tqdm, tqdm]:
    """A localizer's or verifier's two progress bars: its frames' data, then its epochs."""
    bar = tqdm(total=frames or None, desc=data, unit="frame", disable=args.quiet,
               file=sys.stderr)  # fmt: skip
    epochs = tqdm(total=args.epochs, desc=train, unit="epoch", disable=args.quiet,
                  file=sys.stderr)  # fmt: skip
    return bar, epochs


def _train_localizer(args: argparse.Namespace) -> int:
    if args.fine_of is not None:
        _check_fine_of(args.fine_of)
    frames = _data_frames(args, LOCALIZER_FRAMES)
    if args.data is None and frames < 10:
        raise UsageError("handsearch train localizer: --frames must be >= 10 for synthetic data")
    bar, epochs = _bars(args, frames, "crops", "train localizer")

    def progress(epoch: int, loss: float, val_mm) -> None:
        epochs.set_postfix(loss=f"{loss:.4f}", median_mm=f"{val_mm[0]:.1f}",
                           p90_mm=f"{val_mm[1]:.1f}")  # fmt: skip
        epochs.update(1)

    try:
        card = run_localizer_training(
            args.out, data=args.data, frames=frames, epochs=args.epochs, seed=args.seed,
            command=_command(), on_frame=lambda: bar.update(1), progress=progress,
            config=_localizer_config(args), fine_of=args.fine_of,
        )  # fmt: skip
    finally:
        bar.close()
        epochs.close()
    val = card["validation_center_error"]
    first = val.get("first_stage_only")
    first_words = "" if first is None else (
        f"; first stage alone: {first['median_mm']:.1f}, {first['p90_mm']:.1f}")  # fmt: skip
    print(
        f"wrote {args.out} ({card['size_bytes'] / 1e3:.0f} kB); held-out centre error median "
        f"{val['refined']['median_mm']:.1f} mm, p90 {val['refined']['p90_mm']:.1f} mm (depth "
        f"only: {val['depth']['median_mm']:.1f}, {val['depth']['p90_mm']:.1f}{first_words}); "
        f"card {args.out}.card.json"
    )
    return 0


def _train_verifier(args: argparse.Namespace) -> int:
    from handsearch.verify.training import VerifierConfig, run_verifier_training

    for flag, given in (("--init", args.init is not None),
                        ("--anchor", args.anchor != 1.0),
                        ("--draw-scale", args.draw_scale != 1.0)):  # fmt: skip
        if given:
            raise UsageError(f"handsearch train verifier: {flag} is not an option of the verifier")
    frames = _data_frames(args, VERIFIER_FRAMES)
    if args.data is None and frames < 2:
        raise UsageError("handsearch train verifier: --frames must be >= 2 for synthetic data")
    bar, epochs = _bars(args, frames, "hypotheses", "train verifier")

    def progress(epoch: int, loss: float, val_mm) -> None:
        epochs.set_postfix(loss=f"{loss:.3f}", pick_mm=f"{val_mm[0]:.2f}")
        epochs.update(1)

    try:
        card = run_verifier_training(
            args.out, data=args.data, frames=frames, config=VerifierConfig(epochs=args.epochs),
            seed=args.seed, command=_command(), on_frame=lambda: bar.update(1),
            progress=progress,
        )  # fmt: skip
    finally:
        bar.close()
        epochs.close()
    val = card["validation"]
    print(f"wrote {args.out} ({card['size_bytes'] / 1e3:.0f} kB); on {val['frames']} held-out "
          f"frames its pick is {val['verifier_pick_mm']:.2f} mm off, the golden energy's "
          f"{val['golden_pick_mm']:.2f} (best hypothesis {val['best_mm']:.2f}, median "
          f"{val['median_mm']:.2f}); card {args.out}.card.json")  # fmt: skip
    return 0


def _check_init(name: str, path: str) -> None:
    """``--init`` must be a model file of the kind ``name`` is fine-tuned from or goes on from."""
    from handsearch.regressors.zoo import REGRESSORS, model_file_kind

    try:
        kind = model_file_kind(path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"handsearch train {name}: --init: {exc}") from None
    wanted = FINETUNED[name] if name in FINETUNED else REGRESSORS[name].kind
    if kind != wanted:
        how = "is fine-tuned from" if name in FINETUNED else "goes on from"
        raise UsageError(f"handsearch train {name}: --init {path} holds a {kind} model; "
                         f"{name} {how} a {wanted} model")  # fmt: skip


def _command() -> str:
    """The command line as the card records it (empty when not run as ``handsearch train``)."""
    return "handsearch " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["train"] else ""


def train_command(args: argparse.Namespace) -> int:
    """Train a regressor (or an RL policy) and write the model with its figure and card."""
    named = args.regressor in ("rl", "localizer", "verifier")
    check_out_file(f"train {args.regressor}" if named else "train", args.out)
    if named and args.center is not None:
        raise UsageError(f"handsearch train {args.regressor}: --center has no effect here (it "
                         "chooses the crops a regressor trains on)")  # fmt: skip
    if args.learning_rate is not None:
        if args.regressor != "rl" and args.regressor not in WARM_STARTED:
            raise UsageError(f"handsearch train {args.regressor}: --learning-rate is an option "
                             f"of {', '.join(WARM_STARTED)} and rl only")  # fmt: skip
        if not np.isfinite(args.learning_rate) or not 0 < args.learning_rate <= 1:
            raise UsageError(f"handsearch train {args.regressor}: --learning-rate must be in "
                             f"(0, 1], got {args.learning_rate}")  # fmt: skip
    if args.init is not None and args.regressor in WARM_STARTED:
        given = [f"--{flag}" for flag in ("norm", "width") if hasattr(args, flag)]
        if given:
            raise UsageError(f"handsearch train {args.regressor}: {given[0]} comes from the "
                             f"--init model {args.init}; leave it out")  # fmt: skip
    for flag, owners in (("norm", NORM_TRAINED), ("width", WIDTH_TRAINED),
                         ("blocks", ("localizer",))):  # fmt: skip
        if hasattr(args, flag) and args.regressor not in owners:  # absent unless given
            raise UsageError(f"handsearch train {args.regressor}: --{flag} is an option of "
                             f"{', '.join(owners)} only")  # fmt: skip
    if args.own_parents is not None:
        if args.regressor not in HIER_TRAINED:
            raise UsageError(f"handsearch train {args.regressor}: --own-parents is an option "
                             f"of {', '.join(HIER_TRAINED)} only")  # fmt: skip
        if not 0 <= args.own_parents <= 1:
            raise UsageError(f"handsearch train {args.regressor}: --own-parents must be in "
                             f"[0, 1], got {args.own_parents}")  # fmt: skip
    if args.fine_of is not None and args.regressor != "localizer":
        raise UsageError(f"handsearch train {args.regressor}: --fine-of is an option of "
                         "localizer only")  # fmt: skip
    for flag in ("augment", "trees", "depth", "min_leaf"):
        if getattr(args, flag) is not None and args.regressor not in FORESTS:
            raise UsageError(f"handsearch train {args.regressor}: --{flag.replace('_', '-')} "
                             f"is an option of {' and '.join(FORESTS)} only")  # fmt: skip
    if args.regressor == "rl":
        return _train_rl(args)
    if args.regressor == "localizer":
        return _train_localizer(args)
    if args.regressor == "verifier":
        return _train_verifier(args)
    finetuned = args.regressor in FINETUNED
    if not finetuned and args.init is not None and args.regressor not in WARM_STARTED:
        raise UsageError(f"handsearch train {args.regressor}: --init is an option of "
                         f"{', '.join((*WARM_STARTED, *FINETUNED))} only")  # fmt: skip
    if not finetuned and (args.anchor != 1.0 or args.draw_scale != 1.0):
        flag = "--anchor" if args.anchor != 1.0 else "--draw-scale"
        raise UsageError(f"handsearch train {args.regressor}: {flag} is an option of "
                         f"{', '.join(FINETUNED)} only (a fine-tune)")  # fmt: skip
    if finetuned and not (args.anchor >= 0 and args.samples >= 2 and args.draw_scale > 0):
        raise UsageError("handsearch train cnn-pg: needs --anchor >= 0, --samples >= 2 and "
                         f"--draw-scale > 0 (got {args.anchor}, {args.samples} and "
                         f"{args.draw_scale})")  # fmt: skip
    if args.init is not None:  # before the crops are made, not after
        _check_init(args.regressor, args.init)
    frames = _data_frames(args, TRAIN_FRAMES)
    if args.data is None and frames < 10:
        raise UsageError("handsearch train: --frames must be >= 10 for synthetic training data")
    center = args.center or DEFAULT_CENTER
    center_source("train", center, args.data or _default_data(args.regressor))
    command = _command()
    reinforce = None
    if finetuned:
        reinforce = {"samples": args.samples, "anchor": args.anchor, "draw_scale": args.draw_scale}
    card = run_training(
        args.regressor,
        args.out,
        data=args.data,
        frames=frames,
        epochs=args.epochs,
        seed=args.seed,
        command=command,
        quiet=args.quiet,
        regressor_options={**_density_options(args), **_forest_options(args), **_cnn_options(args)},
        center=center,
        init=args.init,
        reinforce=reinforce,
        learning_rate=args.learning_rate,
        own_parents=args.own_parents,
    )
    layers = ", ".join(f"{x:.1f}" for x in card["validation_mm_per_layer"])
    print(
        f"wrote {args.out} ({card['size_bytes'] / 1e6:.1f} MB); validation error per layer "
        f"{layers} mm (mean {card['validation_mm_mean']:.1f}); card {args.out}.card.json"
    )
    return 0
