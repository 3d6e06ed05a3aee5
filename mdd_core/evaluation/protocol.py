"""The standard text-to-motion evaluation protocol (R§6.1: T2M-GPT's evaluation loop) for any motion source.

A *motion source* turns evaluation items (a caption and a ground-truth length) into de-normalised
features; the protocol only draws the items, embeds what the sources return and hands the embeddings
to :mod:`mdd_core.evaluation.metrics`. One replication:

1. the test items (:meth:`HumanML3DFolder.items`: whole clips and sub-span captions, 40..199 frames)
   are shuffled into pools of ``pool`` (32), the remainder dropped (``shuffle=True, drop_last=True``);
2. each item draws one of its captions, a length ⌊L/4⌋·4 (probability 2/3) or (⌊L/4⌋−1)·4 (1/3) and a
   start, all at random; a pool is ordered by caption length, longest first (the reference's collate);
3. ground truth: the crops z-normalised with the *evaluator's* statistics, zero-padded to 196 frames,
   embedded with their lengths; the captions are embedded once and shared by every row;
4. every source gets the same pools; its motions are normalised and padded the same way and embedded
   with ``pred_len = min(len, 196)``;
5. per row: R-precision top-1..3 and MM-Dist over the pools, FID against the ground-truth embeddings of
   the same pools, Diversity over ``diversity_times`` pairs (the same pairs for every row), and for
   stochastic sources MModality: ``mm_repeats`` (30) generations per text for every text (T2M-GPT) or
   for ``mm_texts`` random texts (Guo: 100), ``mm_times`` (10) pairs; the first generation of a text
   is the one the other metrics use. Physical plausibility (:mod:`physics`) of the same motions.

Over ``replications`` (20): mean and ``1.96·std/√n`` (population std), as the reference reports.

Seeds: replication ``r`` draws its pools from ``SeedSequence([seed, r, 0])``, its Diversity pairs from
``[seed, r, 1]``, its MModality texts from ``[seed, r, 2]`` and pairs from ``[seed, r, 3]``; a source
generating pool ``b`` gets ``[seed, r, 4, b, part]`` (part 0: the MModality texts, 1: the others). Every
row sees the same seeds, so rows differ only by their source.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.data.pos import PosTagger, caption_tokens
from mdd_core.errors import DatasetError
from mdd_core.evaluation import metrics
from mdd_core.evaluation.data import crop_length
from mdd_core.evaluation.physics import mean_physics_metrics
from mdd_core.evaluation.words import MAX_TEXT_LEN, WordVectorizer
from mdd_core.representation import features_to_joints

PHYSICS_KEYS = ("skating_ratio", "skating_distance_m", "floating_m", "floating_ratio", "penetration_mean_m",
                "penetration_max_m", "jitter_m_s2")
SEEDING = ("numpy SeedSequence([seed, replication, stream]): stream 0 the pools, 1 the Diversity pairs, "
           "2 the MModality texts, 3 the MModality pairs; [seed, replication, 4, pool, part] a source's generation")
METRIC_KEYS = ("top1", "top2", "top3", "fid", "mm_dist", "diversity", "mmodality")


def derive_seed(*keys: int) -> int:
    """A 63-bit seed from integers through numpy's ``SeedSequence`` (the same on every machine)."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1, np.uint64)[0] >> np.uint64(1))


# -- the test items --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EvalItem:
    """One row of a pool: a test item's drawn caption and its ground-truth crop."""

    index: int  # into TestSet
    name: str
    caption: str
    tokens: tuple[str, ...]  # "word/POS"
    length: int  # ground-truth frames (a multiple of unit_length)
    start: int  # first frame of the ground-truth crop


class TestSet:
    """The items of one split with raw (de-normalised) features and every caption with its tokens."""

    __test__ = False  # not a pytest class

    def __init__(self, folder: HumanML3DFolder, split: str = "test", *, tagger: PosTagger | None = None,
                 unit_length: int = 4) -> None:
        self.folder, self.split = folder, split
        self.fps, self.skeleton = folder.info.fps, folder.info.skeleton
        self.names: list[str] = []
        self.motions: list[np.ndarray] = []
        self.captions: list[list[tuple[str, tuple[str, ...]]]] = []
        for item in folder.items(split):
            if len(item.motion) < 2 * unit_length:
                continue
            caps = []
            for c in item.captions:
                if not c.tokens and tagger is None:
                    raise DatasetError(f"{folder.root / 'texts' / (item.clip_id + '.txt')}: caption {c.text!r} has "
                                       "no word/POS tokens (pass a tagger)")
                caps.append((c.text, tuple(c.tokens) if c.tokens else tuple(caption_tokens(c.text, tagger))))
            self.names.append(item.name)
            self.motions.append(item.motion)
            self.captions.append(caps)

    def __len__(self) -> int:
        return len(self.names)

    def crop(self, item: EvalItem) -> np.ndarray:
        """The ground-truth features (length, D) of an item."""
        return self.motions[item.index][item.start : item.start + item.length]


def sentence_length(tokens: Sequence[str], max_text_len: int = MAX_TEXT_LEN) -> int:
    """Rows the text encoder reads: the tokens (at most ``max_text_len``) plus sos and eos."""
    return min(len(tokens), max_text_len) + 2


def draw_pools(test: TestSet, pool: int, rng: np.random.Generator, *, unit_length: int = 4,
               max_text_len: int = MAX_TEXT_LEN) -> list[list[EvalItem]]:
    """One pass over the items in a random order, cut into pools of ``pool`` (the remainder dropped)."""
    order = rng.permutation(len(test))
    pools = []
    for k in range(0, len(order) - pool + 1, pool):
        items = []
        for i in order[k : k + pool]:
            caps = test.captions[i]
            text, tokens = caps[int(rng.integers(0, len(caps)))]
            motion = test.motions[i]
            length = crop_length(len(motion), unit_length, rng)
            start = int(rng.integers(0, len(motion) - length + 1))
            items.append(EvalItem(int(i), test.names[i], text, tokens, length, start))
        items.sort(key=lambda it: -sentence_length(it.tokens, max_text_len))  # stable: ties keep the draw order
        pools.append(items)
    return pools


# -- sources ---------------------------------------------------------------------------------------

# (items, samples, seed) -> len(items) * samples de-normalised features (T_i, D), item-major
SourceFn = Callable[[Sequence[EvalItem], int, int], list[np.ndarray]]


@dataclasses.dataclass
class MotionSource:
    """A row of the table: a name, how it makes motions, and whether MModality applies (stochastic)."""

    name: str
    generate: SourceFn
    stochastic: bool = False
    description: str = ""


def real_source(test: TestSet) -> MotionSource:
    """Real motion: the item's clip at the ground-truth length from an independently drawn start.

    Guo et al. score real motion in a second pass over the test set, which is why their real FID is
    0.002 and not 0; this redraws only the start, so captions and lengths stay paired with the pool.
    """

    def generate(items: Sequence[EvalItem], samples: int, seed: int) -> list[np.ndarray]:
        rng = np.random.default_rng(seed)
        out = []
        for it in items:
            motion = test.motions[it.index]
            for _ in range(samples):
                start = int(rng.integers(0, len(motion) - it.length + 1))
                out.append(motion[start : start + it.length])
        return out

    return MotionSource("Real motion", generate, False, "the test clip at the ground-truth length, start redrawn")


def vq_source(test: TestSet, vq_vae: Any, name: str = "VQ-VAE (reconstruction)") -> MotionSource:
    """The VQ-VAE's reconstruction of the exact ground-truth crop (encode -> decode at its length)."""
    fpt = vq_vae.config.frames_per_token

    @torch.no_grad()
    def generate(items: Sequence[EvalItem], samples: int, seed: int) -> list[np.ndarray]:
        lengths = [it.length for it in items]
        if any(n % fpt for n in lengths):
            raise ValueError(f"VQ-VAE: ground-truth lengths must be multiples of its {fpt} frames per token")
        device = vq_vae.mean.device
        x = torch.zeros(len(items), max(lengths), vq_vae.config.input_dim, device=device)
        for j, it in enumerate(items):
            x[j, : it.length] = torch.from_numpy(np.ascontiguousarray(test.crop(it))).to(device)
        lens = torch.tensor(lengths, dtype=torch.long)
        rec = vq_vae.denormalize(vq_vae.decode(vq_vae.encode(vq_vae.normalize(x), lens), lens)).float().cpu().numpy()
        return [rec[j, : it.length] for j, it in enumerate(items) for _ in range(samples)]

    return MotionSource(name, generate, False, "encode -> decode of the ground-truth crop")


def pipeline_source(pipe: Any, scale: float, steps: int | None, *, name: str | None = None,
                    max_rows: int = 1024, description: str | None = None) -> MotionSource:
    """An MDD pipeline at guidance scale ``scale`` with ``steps`` steps, given the ground-truth lengths.

    All samples of all prompts of a pool go through the pipeline in batched calls of at most
    ``max_rows`` rows. A length below the pipeline's minimum (36 frames can occur: (⌊40/4⌋−1)·4) is
    generated at the minimum and cut to the ground-truth length; one above its maximum (a model with
    fewer than 49 token positions) is generated at the maximum, shorter than the ground truth.
    Any pipeline with MDDPipeline's call works, e.g. ``mdd_core.peers.pipeline.PeerPipeline`` (whose AR
    kind takes ``steps=None``).
    """
    if max_rows < 1:
        raise ValueError(f"max_rows must be positive, got {max_rows}")

    def generate(items: Sequence[EvalItem], samples: int, seed: int) -> list[np.ndarray]:
        per_call = max(1, max_rows // samples)
        out = []
        for c, k in enumerate(range(0, len(items), per_call)):
            chunk = items[k : k + per_call]
            lengths = [min(max(it.length, pipe.min_frames), pipe.max_frames) for it in chunk]
            res = pipe([it.caption for it in chunk], frames=lengths, samples=samples, scale=scale, steps=steps,
                       seed=derive_seed(seed, c))
            out += [res.features[r, : min(chunk[r // samples].length, int(res.lengths[r]))] for r in range(len(res))]
        return out

    label = name or f"MDD (s = {scale:g}, {steps} steps)"
    return MotionSource(label, generate, True,
                        description or f"pipeline, guidance scale {scale:g}, {steps} steps, GT lengths")


# -- the evaluator ---------------------------------------------------------------------------------


@dataclasses.dataclass
class Evaluation:
    """What scores: an evaluator (``normalise``, ``embed_text``, ``embed_motion``, ``config``), its word
    vectors, and the sentence stated in the output (which evaluator, from where)."""

    evaluator: Any
    words: WordVectorizer
    description: str
    max_text_len: int = MAX_TEXT_LEN
    batch_size: int = 256  # motions embedded per call

    def texts(self, items: Sequence[EvalItem]) -> np.ndarray:
        w, p, lens = self.words.batch([it.tokens for it in items], self.max_text_len)
        return self.evaluator.embed_text(w, p, lens).float().cpu().numpy()

    def motions(self, features: Sequence[np.ndarray], source: str) -> np.ndarray:
        """De-normalised features -> embeddings, padded to ``max_motion_length`` with ``pred_len = min(len, max)``."""
        config = self.evaluator.config
        longest, dim = config.max_motion_length, config.dim_pose
        out = []
        for k in range(0, len(features), self.batch_size):
            chunk = features[k : k + self.batch_size]
            x = np.zeros((len(chunk), longest, dim), dtype=np.float32)
            lens = np.zeros(len(chunk), dtype=np.int64)
            for j, f in enumerate(chunk):
                f = np.asarray(f)
                if f.ndim != 2 or f.shape[1] != dim:
                    raise ValueError(f"{source}: motions must be (T, {dim}) features, got shape {f.shape}")
                lens[j] = min(len(f), longest)
                x[j, : lens[j]] = f[: lens[j]]
            z = self.evaluator.normalise(x)
            z = z * (torch.arange(longest, device=z.device)[None, :, None] < torch.as_tensor(lens, device=z.device)
                     [:, None, None])  # zero padding after normalisation, as the reference pads
            out.append(self.evaluator.embed_motion(z, lens).float().cpu().numpy())
        return np.concatenate(out)


# -- results ---------------------------------------------------------------------------------------


@dataclasses.dataclass
class Stat:
    """Mean and 95% interval (1.96·std/√n, population std) over replications, with the values."""

    mean: float
    interval: float
    values: list[float]

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        v = np.asarray(values, dtype=np.float64)
        return cls(float(v.mean()), float(1.96 * v.std() / math.sqrt(len(v))), [float(x) for x in v])


@dataclasses.dataclass
class RowResult:
    name: str
    description: str
    metrics: dict[str, Stat]  # METRIC_KEYS (mmodality only for stochastic rows) + PHYSICS_KEYS


@dataclasses.dataclass
class ProtocolOptions:
    """The protocol's knobs; defaults are the standard protocol (R§6.1)."""

    replications: int = 20
    pool: int = 32
    diversity_times: int | None = None  # None: 300 if more than 300 pooled items, else 100 (the reference)
    mm_texts: int | None = None  # None: every text (T2M-GPT); N: N random texts (Guo: 100); 0: no MModality
    mm_repeats: int = 30
    mm_times: int = 10
    seed: int = 0
    physics: bool = True
    unit_length: int = 4

    def __post_init__(self) -> None:
        checks = [(self.replications >= 1, "replications must be at least 1"),
                  (self.pool >= 2, "pool must be at least 2"),
                  (self.diversity_times is None or self.diversity_times >= 1, "diversity_times must be positive"),
                  (self.mm_texts is None or self.mm_texts >= 0, "mm_texts must be >= 0"),
                  (self.mm_repeats >= 2 and self.mm_times < self.mm_repeats,
                   "mm_times must be below mm_repeats (pairs are drawn without replacement)"),
                  (self.mm_times >= 1, "mm_times must be positive"), (self.seed >= 0, "seed must be >= 0")]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)


@dataclasses.dataclass
class ProtocolResult:
    options: ProtocolOptions
    evaluator: str
    dataset: str
    split: str
    test_items: int
    pooled_items: int
    diversity_times: int
    mm_texts: int  # texts with MModality generations per replication (0: none)
    rows: list[RowResult]
    ground_truth: dict[str, Stat]  # the ground-truth crops' own R-precision, MM-Dist and Diversity
    notes: list[str]
    seconds: float

    @property
    def length_regime(self) -> str:
        return ("ground-truth lengths: every source makes each item's ground-truth crop length "
                f"(multiples of {self.options.unit_length} frames; embedded with pred_len = min(len, 196))")

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["length_regime"] = self.length_regime
        out["seeding"] = SEEDING
        return out


# -- the protocol ----------------------------------------------------------------------------------


def _row_scores(text: np.ndarray, motion: np.ndarray, gt: np.ndarray | None, pool: int,
                pairs: tuple[np.ndarray, np.ndarray]) -> dict[str, float]:
    top = metrics.r_precision(text, motion, top_k=min(3, pool), batch_size=pool)
    out = {f"top{k + 1}": float(v) for k, v in enumerate(top)}
    out["mm_dist"] = metrics.mm_dist(text, motion, batch_size=pool)
    out["diversity"] = metrics.diversity(motion, *pairs)
    if gt is not None:
        out["fid"] = metrics.frechet_distance(gt, motion)
    return out


def _physics(pool_means: list[dict[str, float]]) -> dict[str, float]:
    # Pools are equally large, so the mean of per-pool means is mean_physics_metrics over all clips.
    out = {k: float(np.mean([m[k] for m in pool_means])) for k in pool_means[0]}
    out["penetration_max_m"] = max(m["penetration_max_m"] for m in pool_means)
    return out


def _run_source(source: MotionSource, pools: list[list[EvalItem]], mm_sets: list[np.ndarray],
                evaluation: Evaluation, repeats: int, keys: tuple[int, int], physics: TestSet | None
                ) -> tuple[np.ndarray, np.ndarray | None, dict[str, float] | None]:
    """One pool at a time (only embeddings are kept): the embeddings of every item's first motion, the
    MModality embeddings (texts, repeats, D) of a stochastic source, and the physics of the first motions."""
    first_emb, multi_emb, plausibility = [], [], []
    for b, (items, mm) in enumerate(zip(pools, mm_sets, strict=True)):
        chosen = sorted(mm.tolist()) if source.stochastic else []
        first: dict[int, np.ndarray] = {}
        if chosen:
            made = source.generate([items[j] for j in chosen], repeats, derive_seed(*keys, 4, b, 0))
            _check_count(source, made, len(chosen) * repeats)
            first.update(zip(chosen, made[::repeats], strict=True))
            multi_emb.append(evaluation.motions(made, source.name).reshape(len(chosen), repeats, -1))
        rest = [j for j in range(len(items)) if j not in first]
        if rest:
            made = source.generate([items[j] for j in rest], 1, derive_seed(*keys, 4, b, 1))
            _check_count(source, made, len(rest))
            first.update(zip(rest, made, strict=True))
        motions = [first[j] for j in range(len(items))]
        first_emb.append(evaluation.motions(motions, source.name))
        if physics is not None:
            joints = [features_to_joints(m, physics.skeleton) for m in motions]
            plausibility.append(mean_physics_metrics(joints, physics.fps, skeleton=physics.skeleton).as_dict())
    multi = np.concatenate(multi_emb) if multi_emb else None
    return np.concatenate(first_emb), multi, _physics(plausibility) if plausibility else None


def _check_count(source: MotionSource, made: list, expected: int) -> None:
    if len(made) != expected:
        raise ValueError(f"{source.name}: returned {len(made)} motions, expected {expected}")


def run_protocol(test: TestSet, sources: Sequence[MotionSource], evaluation: Evaluation,
                 options: ProtocolOptions | None = None, *,
                 progress: Callable[[str], None] | None = None) -> ProtocolResult:
    """Score every source over ``options.replications`` replications of the standard protocol."""
    opts = options or ProtocolOptions()
    started = time.perf_counter()
    say = progress or (lambda message: None)
    n_pools = len(test) // opts.pool
    if n_pools == 0:
        raise DatasetError(f"{test.folder.root} [{test.split}]: {len(test)} items do not fill one pool of {opts.pool}")
    pooled = n_pools * opts.pool
    div_times = opts.diversity_times or (300 if pooled > 300 else 100)
    if pooled <= div_times:
        raise ValueError(f"Diversity: {div_times} pairs need more than {div_times} pooled items, the {test.split} "
                         f"split gives {pooled} (pools of {opts.pool}); ask for fewer (diversity_times, "
                         "--diversity-times)")
    any_stochastic = any(s.stochastic for s in sources)
    mm_texts = 0 if not any_stochastic else (pooled if opts.mm_texts is None else opts.mm_texts)
    if mm_texts > pooled:
        raise ValueError(f"MModality: {mm_texts} texts asked (mm_texts, --mm-texts), the {test.split} split gives "
                         f"{pooled} pooled items")
    physics = opts.physics  # per skeleton: its feet, its unit converted to metres (physics.physics_metrics)
    notes: list[str] = []
    values: dict[str, dict[str, list[float]]] = {s.name: {} for s in sources}
    gt_values: dict[str, list[float]] = {}
    if len(values) != len(sources):
        raise ValueError("sources: row names must be unique")
    for r in range(opts.replications):
        keys = (opts.seed, r)
        pools = draw_pools(test, opts.pool, np.random.default_rng(derive_seed(*keys, 0)), unit_length=opts.unit_length,
                           max_text_len=evaluation.max_text_len)
        text = np.concatenate([evaluation.texts(p) for p in pools])
        gt = np.concatenate([evaluation.motions([test.crop(it) for it in p], "ground truth") for p in pools])
        pairs = metrics.diversity_indices(pooled, div_times, np.random.RandomState(derive_seed(*keys, 1) % 2**32))
        for k, v in _row_scores(text, gt, None, opts.pool, pairs).items():
            gt_values.setdefault(k, []).append(v)
        chosen = np.sort(np.random.default_rng(derive_seed(*keys, 2)).choice(pooled, mm_texts, replace=False))
        mm_sets = [chosen[(chosen >= b * opts.pool) & (chosen < (b + 1) * opts.pool)] - b * opts.pool
                   for b in range(n_pools)]
        mm_pairs = metrics.multimodality_indices(opts.mm_repeats, opts.mm_times,
                                                 np.random.RandomState(derive_seed(*keys, 3) % 2**32))
        for source in sources:
            emb, multi, plausibility = _run_source(source, pools, mm_sets, evaluation, opts.mm_repeats, keys,
                                                   test if physics else None)
            scores = _row_scores(text, emb, gt, opts.pool, pairs)
            if multi is not None:
                scores["mmodality"] = metrics.multimodality_from_indices(multi, *mm_pairs)
            scores.update(plausibility or {})
            for k, v in scores.items():
                values[source.name].setdefault(k, []).append(v)
            say(f"replication {r + 1}/{opts.replications} {source.name}: top-1 {scores['top1']:.3f} "
                f"FID {scores['fid']:.3f}")
    rows = [RowResult(s.name, s.description, {k: Stat.of(v) for k, v in values[s.name].items()}) for s in sources]
    return ProtocolResult(opts, evaluation.description, str(test.folder.root.resolve()), test.split, len(test), pooled,
                          div_times, mm_texts, rows, {k: Stat.of(v) for k, v in gt_values.items()}, notes,
                          time.perf_counter() - started)


__all__ = ["EvalItem", "TestSet", "draw_pools", "sentence_length", "MotionSource", "real_source", "vq_source",
           "pipeline_source", "Evaluation", "Stat", "RowResult", "ProtocolOptions", "ProtocolResult",
           "run_protocol", "derive_seed", "METRIC_KEYS", "PHYSICS_KEYS", "SEEDING"]
