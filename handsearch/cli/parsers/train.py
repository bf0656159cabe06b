"""Parser of ``handsearch train`` (regressors, and ``rl``: a policy for the rl optimizer)."""

from __future__ import annotations

import argparse

from handsearch.cli.common import MAX_SEED, add_center, add_int
from handsearch.names import (
    REGRESSOR_NAMES,
    RL_ACTIONS,
    RL_ALGOS,
    RL_ENVS,
    RL_REFINE_ACTIONS,
    WARM_STARTED,
)

__all__ = [
    "FORESTS",
    "FOREST_AUGMENT",
    "LOCALIZER_FRAMES",
    "MAX_AUGMENT",
    "MAX_TRAIN_FRAMES",
    "RL_FRAMES",
    "TRAIN_FRAMES",
    "VERIFIER_FRAMES",
    "add_parsers",
]

#: Frames a regressor trains on without --frames (synthetic: generated; --data: all, up to).
TRAIN_FRAMES = 10_000
#: Frames of the rl environment without --frames.
RL_FRAMES = 200
#: Frames the localizer trains on without --frames (synthetic, with a forearm).
LOCALIZER_FRAMES = 8000
#: Frames whose HS_CO_P+R chains a verifier trains on without --frames (100 hypotheses each).
VERIFIER_FRAMES = 1000
#: Training frames at most: their 64×64 float32 crops stay in memory (about 3.3 GB).
MAX_TRAIN_FRAMES = 200_000
#: The regressors that take --augment, and its default for them (augmented copies per crop).
FORESTS = ("forest", "forest-holistic")
FOREST_AUGMENT = 1
#: --augment at most: every copy is another set of crops in memory.
MAX_AUGMENT = 10
#: What --norm is an option of: the localizer and the hierarchical CNNs trained from scratch.
NORM_TRAINED = ("localizer", "cnn", "cnn-ego")
#: Regressors whose network width ``--width`` sets.
WIDTH_TRAINED = NORM_TRAINED
#: The hierarchical CNNs, whose finger stages ``--own-parents`` trains from their own parents.
HIER_TRAINED = ("cnn", "cnn-ego")
#: --trees at most: every tree keeps its leaves' training samples in the model file.
MAX_TREES = 64


def add_parsers(jobs: argparse._SubParsersAction, fmt: type[argparse.HelpFormatter]) -> None:
    """Add ``train``."""
    train = jobs.add_parser(
        "train", help="train a regressor, the hand localizer, the verifier or an RL policy",
        formatter_class=fmt,
        description="Train a regressor on labelled frames (any --data spec; default the "
                    "built-in training frames synthetic:third:train, or synthetic:ego:train for "
                    "sgn/mdn/hmdn, rendered on the fly) and write the model file with "
                    "FILE.val.png (validation error per epoch) and FILE.card.json (model card). "
                    "CNNs are checkpointed atomically after every improvement and stop early. "
                    "'train localizer' trains the hand-centre refiner (default data: "
                    f"{LOCALIZER_FRAMES} synthetic frames with a forearm, third-person and "
                    "egocentric alternating, seed 1) and writes FILE and FILE.card.json. "
                    "'train verifier' trains the learned verifier on the HS_CO_P+R chains of "
                    f"{VERIFIER_FRAMES} labelled frames (default synthetic:third:train) and "
                    "writes FILE and FILE.card.json.",
    )  # fmt: skip
    train.add_argument("regressor",
                       choices=[*sorted(REGRESSOR_NAMES), "localizer", "verifier", "rl"],
                       help="a regressor, localizer: the hand-centre refiner, verifier: a "
                            "network that ranks full-pose hypotheses, or rl: a policy for "
                            "the rl optimizer")  # fmt: skip
    train.add_argument(
        "--data",
        metavar="SPEC",
        default=None,
        help="data spec, or a shard directory (default: synthetic:third:train, "
        "synthetic:ego:train for sgn/mdn/hmdn; rl: synthetic:third:train)",
    )
    add_int(
        train,
        "--frames",
        default=None,
        low=0,
        high=MAX_TRAIN_FRAMES,
        help=f"frames to use (0 = all of --data); default "
        f"{TRAIN_FRAMES} for a regressor, {RL_FRAMES} for rl, {VERIFIER_FRAMES} for the "
        f"verifier (with --data: all of it, up to that)",
    )
    add_int(train, "--epochs", default=30, high=10_000,
            help="CNN, SGN, MDN, HMDN, localizer and verifier epochs at most; rl --algo "
                 "bc: passes over the collected steps")  # fmt: skip
    add_int(train, "--components", default=20, high=1000,
            help="mdn, hmdn: C, Gaussians of the occluded mixture")  # fmt: skip
    train.add_argument("--loss", choices=["soft", "hard"], default="soft",
                       help="hmdn: soft (eqs. 6.10-6.11) or hard (eqs. 6.8-6.9) loss")  # fmt: skip
    add_int(train, "--augment", default=None, low=0, high=MAX_AUGMENT, metavar="K",
            help=f"forest, forest-holistic: K augmented copies of every training crop added "
                 f"to the originals (the CNNs' in-plane rotation ±30°, translation ±0.08, "
                 f"scale 0.9-1.1, image and joints alike); 0 = none; default "
                 f"{FOREST_AUGMENT}")  # fmt: skip
    add_int(train, "--trees", default=None, low=1, high=MAX_TREES,
            help="forest, forest-holistic: trees per forest (default 3)")  # fmt: skip
    add_int(train, "--depth", default=None, low=1, high=64,
            help="forest, forest-holistic: depth of a tree at most (default 15)")  # fmt: skip
    add_int(train, "--min-leaf", default=None, low=1, high=100_000,
            help="forest, forest-holistic: training samples a leaf holds at least "
                 "(default 5)")  # fmt: skip
    train.add_argument("--norm", action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                       help=f"{', '.join(NORM_TRAINED)}: batch normalisation after every "
                            "convolution (default: on for the localizer; off for the "
                            "CNNs, the thesis' networks)")  # fmt: skip
    train.add_argument("--own-parents", type=float, default=None, metavar="F",
                       help="cnn, cnn-ego: the fraction of fingers whose finger stages train "
                            "from the network's own estimates of their parents (whole "
                            "chains, as the hierarchy runs) instead of the true parents "
                            "plus noise (default 0)")  # fmt: skip
    add_int(train, "--seed", default=0, low=0, high=MAX_SEED, help="random seed")
    add_center(train, default=None)  # None: refined for a regressor, refused for rl or localizer
    train.add_argument("--out", required=True, metavar="FILE", help="model file to write")
    train.add_argument("--quiet", action="store_true", help="no progress bars")
    train.add_argument("--init", default=None, metavar="FILE",
                       help=f"{', '.join(WARM_STARTED)}: go on training the model in FILE "
                            "(a warm start: its network, width and output ranges; the new "
                            "frames fine-tune it; a smaller --learning-rate suits); "
                            "cnn-pg: the HierCNN model to start from (default: the "
                            "shipped cnn)")  # fmt: skip
    train.add_argument("--learning-rate", type=float, default=None, metavar="LR",
                       help=f"the optimiser's (Adam) step size: {', '.join(WARM_STARTED)} "
                            "(default 0.001) and rl (default 0.0003)")  # fmt: skip
    pg = train.add_argument_group("cnn-pg (HierCNN fine-tuned through its sampling by REINFORCE)")
    pg.add_argument("--anchor", type=float, default=1.0, metavar="W",
                    help="weight of the supervised loss beside the policy gradient")  # fmt: skip
    pg.add_argument("--draw-scale", type=float, default=1.0, metavar="S",
                    help="the training chains' spread as a multiple of the proposal "
                         "spread (below 1: parents nearer the truth, as HSO's search "
                         "leaves them)")  # fmt: skip
    loc = train.add_argument_group("network size (the localizer; --width also cnn, cnn-ego)")
    # absent unless given: LocalizerConfig's defaults (not imported: it brings torch to --help)
    add_int(loc, "--width", default=argparse.SUPPRESS, low=1, high=256,
            help="channels of the first convolution (localizer: then 2×, 4×, 4×; default "
                 "16); cnn, cnn-ego: of every sub-network's first convolution (default 8, "
                 "the thesis' size)")  # fmt: skip
    add_int(loc, "--blocks", default=argparse.SUPPRESS, low=1, high=8,
            help="convolutions per resolution after the first (default 2)")  # fmt: skip
    loc.add_argument("--fine-of", default=None, metavar="FILE",
                     help="localizer: train a fine stage (starts a few mm off, a 160 mm "
                          "cube, 2 steps within 30 mm) on top of the refiner in FILE and "
                          "write both to --out")  # fmt: skip
    rl = train.add_argument_group(
        "rl (PPO, A2C, SAC or imitation on an environment; needs the rl extra)"
    )
    rl.add_argument("--algo", default="ppo", choices=RL_ALGOS,
                    help="SB3 algorithm (sac: continuous actions only), or bc: behaviour "
                         "cloning of the oracle's residual actions (privileged: the labels "
                         "teach, only in training; HierarchicalPose-v0)")  # fmt: skip
    rl.add_argument("--env", default="HierarchicalPose-v0", choices=RL_ENVS,
                    help="environment to train on: HSO's layers, or PoseRefine-v0 (10 "
                         "steps on the regressor's full-pose estimate)")  # fmt: skip
    add_int(rl, "--timesteps", default=20000, high=10**9,
            help="environment steps (bc: oracle-labelled steps collected)")  # fmt: skip
    rl.add_argument("--proposals", choices=sorted(REGRESSOR_NAMES), default="forest",
                    help="regressor whose proposals the environment observes")  # fmt: skip
    add_int(rl, "--samples", default=16, high=10_000,
            help="M, proposal samples per observation (cnn-pg: chains per crop, >= 2)")  # fmt: skip
    rl.add_argument("--discrete", action="store_true",
                    help="pick-a-proposal actions instead of joint positions")  # fmt: skip
    rl.add_argument("--action", default=None,
                    choices=tuple(dict.fromkeys(RL_ACTIONS + RL_REFINE_ACTIONS)),
                    help="HierarchicalPose-v0: continuous actions as joints (absolute, the "
                         "default), as offsets from the proposals' mean in units of their "
                         "spread, ±3σ (residual), or as a search distribution whose "
                         "least-silver candidate answers (search); PoseRefine-v0: steps on "
                         "the 26 kinematic parameters (params, the default), on the "
                         "joints (joints), a distribution over parameter steps whose "
                         "least-golden step is taken, no step among them (search), or the "
                         "part of the hand to search so (parts: rotation, wrist or one "
                         "finger)")  # fmt: skip
    add_int(rl, "--search-samples", default=16, high=100_000,
            help="search, parts: candidates per step (PoseRefine-v0: no step among them)",
            )  # fmt: skip
    rl.add_argument("--reward", default=None, metavar="NAME|TERM=W,...",
                    help="silver (HierarchicalPose-v0's default), golden (PoseRefine-v0's), "
                         "both, error (privileged: decrease of the joint error against the "
                         "labels) or weights such as error=1,silver=0.1 (PoseRefine-v0: "
                         "golden and error terms)")  # fmt: skip
    add_int(rl, "--envs", default=8, high=4096, help="copies of the native vector environment")
    rl.add_argument("--separate-features", action="store_true",
                    help="ppo, a2c: an image network for the actor and one for the critic "
                         "(default: one shared), so the value loss cannot move the "
                         "actions")  # fmt: skip
    rl.add_argument("--log-std", type=float, default=-2.0, metavar="S",
                    help="initial log standard deviation of a continuous policy's actions "
                         "(-2: e^-2 = 0.14 of the action range; residual: 0.4σ of the "
                         "proposals)")  # fmt: skip
    add_int(rl, "--eval-frames", default=50, high=1000,
            help="held-out frames (built-in test set) the policy is evaluated on")  # fmt: skip
    add_int(rl, "--eval-every", default=None, low=0, high=10**9,
            help="evaluate every this many steps (default: a tenth of --timesteps; 0: at the "
                 "start and the end only)")  # fmt: skip
    train.set_defaults(handler="handsearch.cli.train:train_command")
