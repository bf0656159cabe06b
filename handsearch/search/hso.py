"""Hierarchical Sampling Optimization (Chapter 5.2): N chains × per-layer search, golden pick.

For each of N chains and each layer l, the regressor proposes a distribution over the
layer's joints conditioned on the chain's earlier layers; M samples are drawn and the
optimizer searches them against the silver energy with a budget of M evaluations
(eq. 5.1); the N full poses are scored by the golden energy and the best is returned
(eq. 5.2). Everything is batched across chains: one regressor call and one optimizer
call per layer serve all chains of all frames.

Three modes of a layer:

* search (default) — M samples, then the optimizer on the silver energy;
* ``silver=False`` — each chain takes one sample per layer and the N full poses go
  straight to golden selection (what Chapter 5.5 recommends for good proposals);
* ``optimizer=None`` — deterministic: the proposal's mean, one chain (the HierCNN /
  HierForest / holistic baselines of Table 5.1).

The search space of a layer is its joint positions in normalised crop coordinates
(``space="joints"``, the default), or the bone-rotation space of Chapter 4.6 with the
kinematic-constraint energy of eq. 4.7 (``space="bones"``: palm quaternion and
translation, then one bone rotation per finger and layer, bone lengths kept; see
:mod:`handsearch.search.bone_space`). In the bone space the per-layer energy recorded in
:attr:`Estimate.silver` is that energy, not the plain silver energy.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handsearch.data.frame import Frame
from handsearch.energy import GoldenEnergy, SilverEnergy
from handsearch.energy.golden import ARM_MODES
from handsearch.energy.observation import check_near
from handsearch.energy.silver import check_silver_options
from handsearch.energy.thickness import fit_thickness
from handsearch.hand.skeleton import LAYERS, NUM_JOINTS
from handsearch.localize.centers import (
    CenterSource,
    DepthCenters,
    resolve_center,
)
from handsearch.localize.hand_size import CROP_SCALES, crop_factors, palm_sizes
from handsearch.names import DEFAULT_CENTER
from handsearch.optimizers import BatchProblem, Optimizer, make, minimize_batch
from handsearch.regressors.base import Context, Regressor, chained_mean
from handsearch.regressors.inputs import CropBatch
from handsearch.regressors.proposals import Proposal
from handsearch.search.bone_space import BoneSpace
from handsearch.search.recombine import RECOMBINE_AVERAGE, SELECTIONS, recombine, recombine_mean
from handsearch.verify.verifier import Verifier, load_verifier, rank_sum_pick

__all__ = ["GOLDEN_OPTIONS", "HSO", "SEARCH_SILVER", "SELECTION_GOLDEN", "THICKNESS_MODES",
           "Estimate"]  # fmt: skip


@dataclass
class Estimate:
    """The result for one frame: the chosen pose, every chain's pose and their energies.

    ``pose`` ``(21, 3)`` mm (camera frame), ``chains`` ``(N, 21, 3)`` mm, ``silver``
    ``(N, 4)`` the best silver energy each chain reached per layer (NaN where no
    search ran), ``golden`` ``(N,)``, ``best`` the chosen chain, ``seconds`` the time
    per stage for the batch this frame was in, divided by its frame count;
    ``thickness`` the scale of the default hand's thickness the golden energy
    selected with (fitted per frame by default, :mod:`handsearch.energy.thickness`);
    ``crop_scale`` how much larger than 250 mm the frame's crop cube was made for its
    hand's size (:mod:`handsearch.localize.hand_size`; 1: not rescaled).
    """

    pose: np.ndarray
    chains: np.ndarray
    silver: np.ndarray
    golden: np.ndarray
    best: int
    seconds: dict[str, float] = field(default_factory=dict)
    thickness: float = 1.0
    crop_scale: float = 1.0


def _contexts(batch: CropBatch, fixed: np.ndarray, layer: int) -> list[dict[str, Any]]:
    """What a policy-based optimizer observes per chain: the depth crop, the joints fixed
    so far (crop uvd, the rest zero), which joints those are, and the layer."""
    mask = np.zeros(NUM_JOINTS, dtype=np.int8)
    for ids in LAYERS[:layer]:
        mask[list(ids)] = 1
    pose = np.where(mask[:, None].astype(bool), fixed, 0.0)  # (n, N, 21, 3)
    return [{"depth": batch.images[b], "pose": pose[b, c], "fixed": mask, "layer": layer}
            for b in range(fixed.shape[0]) for c in range(fixed.shape[1])]  # fmt: skip


#: The golden-energy options HSO takes (``golden_options=``): the energy's own and
#: ``thickness``, how the sphere model's thickness is chosen per frame.
GOLDEN_OPTIONS = ("arm", "arm_offset_mm", "tau_mm", "background_mm", "near", "thickness")
#: ``thickness``: ``"fit"`` (:func:`~handsearch.energy.thickness.fit_thickness` on the
#: frame's chains) or ``"default"`` (the default hand's).
THICKNESS_MODES = ("fit", "default")
#: How HSO's golden energy selects unless ``golden_options`` say otherwise, for the
#: golden pick and the recombination alike: depth differences truncated at 25 mm
#: (wave 1: 50), hypothesis hand on observed background charged 15 mm a pixel
#: (wave 1: 50), the sphere model's thickness fitted per frame (wave 1: the default
#: hand's). Chosen on 100 held-out third-person frames (frames 200,000 on of
#: ``synthetic:third:train``), on which they lowered the recombined answer of ``run
#: --regressor cnn --optimizer pso`` from 6.69 to 6.13 mm and HS_CO_P's golden pick
#: from 8.35 to 8.09 (README, *Selection*). ``{"tau_mm": 50, "background_mm": 50,
#: "thickness": "default"}`` is wave 1's energy.
SELECTION_GOLDEN: dict[str, Any] = {"tau_mm": 25.0, "background_mm": 15.0, "thickness": "fit"}
#: The silver energy's options in HSO's search where not given: a joint behind the
#: observed surface is charged at most 5 mm (:class:`~handsearch.energy.SilverEnergy`'s
#: own default, and the environments' reward, keep 40). A small cap is a toll for being
#: behind the surface that no longer ranks hidden hypotheses by their depth. Chosen on
#: held-out frames (frames 200,000 on of ``synthetic:VIEW:train``, 100 each; cap 40 ->
#: 5): ``run --regressor cnn --optimizer pso`` 6.16 -> 5.79 and 6.05 -> 5.83 mm on two
#: sets, HS_CO_P 8.07 -> 7.78 and 8.05 -> 8.08, HS_FO_P 15.22 -> 14.30, egocentric
#: HS_CO_P 14.91 -> 14.79 (README, *Energies*).
SEARCH_SILVER: dict[str, Any] = {"behind_cap_mm": 5.0}


def _golden_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """Golden-energy options over :data:`SELECTION_GOLDEN`, checked now (unknown keys,
    bad values) rather than mid-run."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(GOLDEN_OPTIONS))
    if unknown:
        raise ValueError(f"unknown golden option(s) {', '.join(unknown)}; known: "
                         f"{', '.join(GOLDEN_OPTIONS)}")  # fmt: skip
    options = {**SELECTION_GOLDEN, **options}
    arm = options.get("arm", "count")
    if arm not in ARM_MODES:
        raise ValueError(f"unknown golden arm mode {arm!r}; known: {', '.join(ARM_MODES)}")
    if options["thickness"] not in THICKNESS_MODES:
        raise ValueError(f"unknown golden thickness mode {options['thickness']!r}; known: "
                         f"{', '.join(THICKNESS_MODES)}")  # fmt: skip
    for key in ("tau_mm", "background_mm"):
        value = options[key]
        if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0
                and (value > 0 or key != "tau_mm")):  # fmt: skip
            raise ValueError(f"golden option {key} must be a number > 0 (background_mm: >= 0), "
                             f"got {value!r}")  # fmt: skip
    check_near(options.get("near", "occluder"))
    return options


class HSO:
    """The HSO pipeline around a regressor and an optimizer.

    ``chains`` is N, ``samples`` M (also each layer's silver budget per chain);
    ``optimizer`` a registered name, an instance, or None for the deterministic
    regressor; ``silver=False`` skips the per-layer search; ``space`` is ``"joints"``
    or ``"bones"`` (the kinematic search space of Chapter 4.6, ``temperature_mm`` its
    silver temperature; ``bone_samples="proposal"`` starts the search from the
    proposal's samples encoded into that space, ``"prior"`` from the hand-set prior
    N(φ, Σ) around the proposal mean, as the thesis does). ``center`` says where each
    frame's crop goes (:func:`handsearch.localize.resolve_center`: ``"refined"``, the
    default the shipped regressors were trained on, ``"depth"``, ``"gt"``, a centre
    file, or a :class:`~handsearch.localize.CenterSource`); a centre file needs the
    frames' ``indices`` in the data at :meth:`estimate`. ``silver_options`` are passed
    over :data:`SEARCH_SILVER` to each frame's :class:`~handsearch.energy.SilverEnergy`
    (``behind_cap_mm``, ``occlusion``, ``near``; unknown keys are refused here),
    ``golden_options`` over :data:`SELECTION_GOLDEN` to its
    :class:`~handsearch.energy.GoldenEnergy` (``arm``, ``arm_offset_mm``, ``tau_mm``,
    ``background_mm``, ``near``) and ``thickness`` (:data:`THICKNESS_MODES`).
    ``select`` is how the answer is chosen among the chains: ``"golden"`` (the
    thesis: the chain of lowest golden energy) or ``"recombine"``: finger by finger from
    the chains, ``recombine_passes`` rounds (:mod:`handsearch.search.recombine`). With
    ``recombine_average`` k > 1 (the default 10) the consensus form: the mean of the k
    chains of lowest golden energy, then each finger the mean of its k best candidates;
    with 1 the greedy form: from the golden pick, each finger from whichever chain
    lowers the golden energy of the whole pose. ``"verifier"`` picks the chain the
    learned verifier ranks first (``verifier``: a :class:`~handsearch.verify.Verifier`
    or its model file; default the shipped ``verifier.pt``), ``"verifier+golden"`` the
    chain whose within-frame ranks by the verifier and by the golden energy sum lowest
    (ties to the lower golden energy). ``spread`` scales every draw's distance
    from its proposal's mean (``x ← μ + spread · (x − μ)``; a Gaussian's standard
    deviation times ``spread``): the thesis jitters the CNN's estimate "with manually
    set variance" (Chapter 6.1), and the golden pick gains from tighter draws than the
    regressor's held-out residuals give, recombination from the full spread (README,
    *Proposal spread*). 1 (the default) draws the regressor's own distribution.
    ``crop_scale`` sizes each frame's crop cube: ``"palm"`` (the default) grows or
    shrinks it for a hand whose palm, as the regressor first sees it, is outside the
    trained sizes, ``"fixed"`` keeps 250 mm (:mod:`handsearch.localize.hand_size`).
    """

    def __init__(
        self,
        regressor: Regressor,
        optimizer: str | Optimizer | None = "pso",
        *,
        chains: int = 100,
        samples: int = 150,
        silver: bool = True,
        optimizer_options: dict[str, Any] | None = None,
        energy_space: str = "crop",
        space: str = "joints",
        temperature_mm: float = 10.0,
        bone_samples: str = "proposal",
        center: str | CenterSource | None = DEFAULT_CENTER,
        silver_options: dict[str, Any] | None = None,
        golden_options: dict[str, Any] | None = None,
        select: str = "golden",
        recombine_passes: int = 2,
        recombine_average: int = RECOMBINE_AVERAGE,
        spread: float = 1.0,
        crop_scale: str = "palm",
        verifier: Verifier | str | Path | None = None,
    ) -> None:
        if crop_scale not in CROP_SCALES:
            raise ValueError(f"unknown crop scale {crop_scale!r}; known: {', '.join(CROP_SCALES)}")
        self.crop_scale = crop_scale
        if not (isinstance(spread, (int, float)) and np.isfinite(spread) and spread > 0):
            raise ValueError(f"spread must be a positive number, got {spread!r}")
        self.spread = float(spread)
        if select not in SELECTIONS:
            raise ValueError(f"unknown selection {select!r}; known: {', '.join(SELECTIONS)}")
        if not (isinstance(recombine_passes, int) and recombine_passes >= 1):
            raise ValueError(f"recombine_passes must be an integer >= 1, got {recombine_passes!r}")
        if not (isinstance(recombine_average, int) and recombine_average >= 1):
            raise ValueError(
                f"recombine_average must be an integer >= 1, got {recombine_average!r}"
            )
        self.select, self.recombine_passes = select, recombine_passes
        self.verifier = None
        if select.startswith("verifier"):
            self.verifier = verifier if isinstance(verifier, Verifier) else load_verifier(verifier)
        elif verifier is not None:
            raise ValueError(f"a verifier is used by select='verifier' or 'verifier+golden' "
                             f"only, not select={select!r}")  # fmt: skip
        self.recombine_average = recombine_average
        if chains < 1 or samples < 1:
            raise ValueError(f"chains and samples must be >= 1, got N={chains}, M={samples}")
        if space not in ("joints", "bones"):
            raise ValueError(f"unknown search space {space!r}; known: joints, bones")
        if not temperature_mm > 0:
            raise ValueError(f"temperature_mm must be positive, got {temperature_mm}")
        if bone_samples not in ("proposal", "prior"):
            raise ValueError(f"unknown bone_samples {bone_samples!r}; known: proposal, prior")
        self.regressor = regressor
        self.optimizer = optimizer
        self.deterministic = optimizer is None and silver
        self.chains = 1 if self.deterministic else int(chains)
        self.samples, self.silver = int(samples), bool(silver)
        self.optimizer_options = dict(optimizer_options or {})
        self.energy_space = energy_space
        self.space, self.temperature_mm = space, float(temperature_mm)
        self.bone_samples = bone_samples
        self.center = resolve_center(center)
        self.silver_options = {**SEARCH_SILVER, **check_silver_options(silver_options)}
        self.golden_options = _golden_options(golden_options)
        self.draw = self._samples_to_draw()

    def estimate(
        self,
        frames: list[Frame],
        rng: np.random.Generator | int,
        *,
        indices: Sequence[int] | None = None,
    ) -> list[Estimate]:
        """Estimate the pose of each frame (one batch: one regressor call per layer).

        A frame without a measured pixel is refused, naming it (its ``meta["source"]``,
        else its place in the batch); :func:`handsearch.search.run.run_pipeline` skips
        such frames, and frames without a hand, before they get here. ``indices`` are
        the frames' positions in their data (a centre file picks its lines by them);
        the time of finding the centres counts as ``crop``.
        """
        for b, frame in enumerate(frames):
            if not frame.has_hand:
                where = frame.meta.get("source", f"frame {b} of the batch")
                raise ValueError(f"{where}: depth image has no valid pixel (all zero): no hand")
        rng = np.random.default_rng(rng)
        times: dict[str, float] = {"crop": 0.0, "propose": 0.0, "search": 0.0, "golden": 0.0}
        t0 = time.perf_counter()
        # the depth-only estimate stays inside CropBatch: exactly the crops of before
        centers = (None if type(self.center) is DepthCenters
                   else self.center.centers(frames, indices))  # fmt: skip
        batch = CropBatch.from_frames(frames, centers=centers)
        factors = np.ones(len(frames))
        if self.crop_scale == "palm":  # the regressor's palm on this crop sizes the next
            factors = crop_factors(palm_sizes(self.regressor, batch))
            if np.any(factors != 1.0):
                batch = CropBatch.from_frames(
                    frames, centers=np.stack([c.center for c in batch.crops]),
                    cube_mm=[c.cube_mm * f for c, f in zip(batch.crops, factors)],
                )  # fmt: skip
        silvers = [SilverEnergy(f, space=self.energy_space, crop=c, **self.silver_options)
                   for f, c in zip(frames, batch.crops)]  # fmt: skip
        times["crop"] += time.perf_counter() - t0
        n, chains = len(frames), self.chains
        fixed = np.zeros((n, chains, NUM_JOINTS, 3))
        best_silver = np.full((n, chains, 4), np.nan)
        if self.deterministic:  # one chain: each layer's mean given the earlier means
            t0 = time.perf_counter()
            fixed[:, 0] = chained_mean(self.regressor, batch)
            times["propose"] += time.perf_counter() - t0
        for layer, ids in [] if self.deterministic else enumerate(LAYERS):
            t0 = time.perf_counter()
            proposal = self.regressor.propose(batch, Context(layer, fixed))
            times["propose"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            if not self.silver:
                x = self._draw(proposal, 1, rng)[:, :, 0]
            else:
                prior = self.space == "bones" and self.bone_samples == "prior"
                samples = None if prior else self._draw(proposal, self.draw, rng)
                if self.space == "bones":
                    x, f = self._search_bones(batch, silvers, samples, proposal.mean, fixed,
                                              layer, rng)  # fmt: skip
                else:
                    x, f = self._search(batch, silvers, samples, ids, rng,
                                        _contexts(batch, fixed, layer))  # fmt: skip
                best_silver[:, :, layer] = f
            fixed[:, :, list(ids)] = x.reshape(n, chains, len(ids), 3)
            times["search"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        poses = batch.to_xyz(fixed)  # (n, chains, 21, 3) mm
        results = []
        options = {k: v for k, v in self.golden_options.items() if k != "thickness"}
        for b, frame in enumerate(frames):
            thickness = 1.0
            if chains == 1:
                golden = np.full(1, np.nan)
            else:
                energy = GoldenEnergy(frame, space=self.energy_space, crop=batch.crops[b],
                                      **options)  # fmt: skip
                golden = energy(poses[b])
                if self.golden_options["thickness"] == "fit":
                    energy, thickness = fit_thickness(energy, poses[b], energies=golden)
                    golden = golden if thickness == 1.0 else energy(poses[b])
            best = int(np.nanargmin(golden)) if chains > 1 else 0
            if chains > 1 and self.verifier is not None:
                best = self._verified_pick(batch.images[b], poses[b], batch.crops[b], golden)
            pose = poses[b, best]
            if chains > 1 and self.select == "recombine" and self.recombine_average > 1:
                pose, _ = recombine_mean(energy, poses[b], k=self.recombine_average,
                                         passes=self.recombine_passes, energies=golden)  # fmt: skip
            elif chains > 1 and self.select == "recombine":
                pose, _ = recombine(energy, poses[b], best, passes=self.recombine_passes,
                                    energies=golden)  # fmt: skip
            results.append(Estimate(pose, poses[b], best_silver[b], golden, best,
                                    thickness=thickness, crop_scale=float(factors[b])))  # fmt: skip
        times["golden"] += time.perf_counter() - t0
        for r in results:
            r.seconds = {k: v / n for k, v in times.items()}
        return results

    def _verified_pick(self, image: np.ndarray, poses: np.ndarray, crop: Any,
                       golden: np.ndarray) -> int:  # fmt: skip
        """The chain the verifier picks (``select="verifier"``), or the lowest sum of its and
        the golden energy's within-frame ranks (``"verifier+golden"``)."""
        scores = self.verifier.score_poses(image, poses, crop)
        if self.select == "verifier":
            return int(np.argmin(scores))
        return rank_sum_pick(scores, golden)

    def _draw(self, proposal: Proposal, m: int, rng: np.random.Generator) -> np.ndarray:
        """``m`` draws of each proposal, pulled to its mean by :attr:`spread`."""
        samples = proposal.sample(m, rng)
        if self.spread == 1.0:
            return samples
        mean = proposal.mean[..., None, :]
        return mean + self.spread * (samples - mean)

    def _samples_to_draw(self) -> int:
        """Samples per chain and layer to draw: what the optimizer reads of its M initial
        ones (PSO: its swarm), but at least 30 (or M) so their spread is a fair scale."""
        if self.optimizer is None or not self.silver:
            return self.samples
        probe = (make(self.optimizer, **self.optimizer_options)
                 if isinstance(self.optimizer, str) else self.optimizer)  # fmt: skip
        needed = probe.initial_needed(self.samples)
        if needed is None:
            return self.samples
        return max(min(int(needed), self.samples), min(30, self.samples))

    def _search(
        self,
        batch: CropBatch,
        silvers: list[SilverEnergy],
        samples: np.ndarray,
        ids: tuple[int, ...],
        rng: np.random.Generator,
        contexts: list[dict[str, Any]] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The optimizer on every chain's layer problem: best points ``(n, N, d)``, energies."""
        n, chains, m, d = samples.shape
        k = len(ids)
        # M, not the samples drawn, is the budget: the optimizer reads only what it needs

        def energy(x: np.ndarray) -> np.ndarray:  # (n*N, P, d) crop uvd -> (n*N, P)
            p = x.shape[1]
            per_frame = x.reshape(n, chains * p, k, 3)
            out = np.empty((n, chains * p))
            for b in range(n):
                out[b] = silvers[b].from_crop(per_frame[b], ids)
            return out.reshape(n * chains, p)

        flat = samples.reshape(n * chains, m, d)
        scale = np.maximum(flat.std(axis=1), 1e-3)  # the proposal's own spread per coordinate
        problem = BatchProblem(energy=energy, initial=flat, scale=scale, contexts=contexts)
        results = minimize_batch(self.optimizer, problem, self.samples, rng,
                                 **self.optimizer_options)  # fmt: skip
        x = results.x.reshape(n, chains, d)
        f = results.f.reshape(n, chains)
        return x, f

    def _search_bones(
        self,
        batch: CropBatch,
        silvers: list[SilverEnergy],
        samples: np.ndarray | None,
        mean: np.ndarray,
        fixed: np.ndarray,
        layer: int,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Partial PSO in the bone-rotation space (eq. 4.7): best points ``(n, N, 3K)``."""
        n, chains, d = mean.shape
        m = self.draw if samples is None else samples.shape[2]
        ids = list(LAYERS[layer])
        k = len(ids)
        to_mm = batch.to_xyz  # crop uvd -> camera mm, per frame
        space = BoneSpace(
            layer,
            to_mm(fixed).reshape(n * chains, NUM_JOINTS, 3),
            to_mm(mean.reshape(n, chains, k, 3)).reshape(n * chains, k, 3),
            temperature_mm=self.temperature_mm,
        )
        if samples is None:  # Chapter 4.6: hypotheses from the prior N(φ, Σ) around φ
            noise = rng.standard_normal((n * chains, m, space.dim))
            initial = space.mean[:, None] + noise * space.sigma
        else:  # the proposal's own samples, encoded into the space
            initial = space.encode(to_mm(samples.reshape(n, chains, m, k, 3)).reshape(-1, m, k, 3))

        def energy(params: np.ndarray) -> np.ndarray:  # (n*N, P, dim) -> (n*N, P)
            p = params.shape[1]
            joints = space.decode(params).reshape(n, chains * p, k, 3)
            silver = np.stack([silvers[b](joints[b], ids) for b in range(n)])
            return space.prior(params) + silver.reshape(n * chains, p) / self.temperature_mm

        problem = BatchProblem(energy=energy, initial=initial, scale=space.sigma)
        results = minimize_batch(self.optimizer, problem, self.samples, rng,
                                 **self.optimizer_options)  # fmt: skip
        best = results.x[:, None]  # (n*N, 1, dim)
        joints = space.decode(best).reshape(n, chains, k, 3)
        crop = np.stack([c.xyz_to_crop(j) for c, j in zip(batch.crops, joints)])
        f = results.f.reshape(n, chains)
        return crop.reshape(n, chains, d), f
