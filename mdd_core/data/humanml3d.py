"""Reader and writer of the HumanML3D folder layout.

A dataset folder (HumanML3D, KIT-ML, or one this project builds) holds::

    new_joint_vecs/<id>.npy   (T-1, 263) float32 features (251 for KIT)
    new_joints/<id>.npy       (T-1, 22, 3) float32 joints recovered from the features
    texts/<id>.txt            lines "caption#word/POS word/POS ...#start#end" (seconds; 0#0 = whole clip)
    train.txt val.txt test.txt (train_val.txt, all.txt)   one id per line
    Mean.npy Std.npy          (D,) float32, HumanML3D's group-averaged statistics
    dataset.json              this project's metadata (absent in upstream HumanML3D: defaults apply)

A user's real HumanML3D or KIT-ML folder works unchanged. Items follow T2M-GPT's
dataset code: a caption with a start/end becomes its own item cropped to that span,
and items are kept when ``min_frames <= len < 200`` (HumanML3D: 40, KIT: 24).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdd_core.errors import DatasetError
from mdd_core.io import atomic_write_text
from mdd_core.skeleton import SKELETONS, get_skeleton

SPLITS = ("train", "val", "test")
CAPTION_KINDS = ("curated", "automatic")
MAX_ITEM_FRAMES = 200  # T2M-GPT keeps items shorter than this


@dataclass
class DatasetInfo:
    """``dataset.json``: what a dataset is and what it may be used for (SPEC §11)."""

    name: str
    skeleton: str = "t2m"
    fps: float = 20.0
    source: str = "unknown"
    caption_kind: str = "curated"  # "curated" (human captions) or "automatic" (captioner)
    licence: str = "unknown"
    commercial_use: bool = False
    description: str = ""
    statistics: dict = field(default_factory=dict)
    acknowledgement: str = ""
    sources: list = field(default_factory=list)  # per source: name, licence, commercial_use, share_alike, attribution

    def __post_init__(self) -> None:
        if self.caption_kind not in CAPTION_KINDS:
            raise DatasetError(f"dataset.json: caption_kind {self.caption_kind!r} must be one of {CAPTION_KINDS}")
        get_skeleton(self.skeleton)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, ensure_ascii=False) + "\n"

    @classmethod
    def from_file(cls, path: Path) -> DatasetInfo:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path}: cannot read dataset.json ({exc})") from None
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise DatasetError(f"{path}: unknown keys {unknown}")
        return cls(**data)


@dataclass(frozen=True)
class Caption:
    """One line of ``texts/<id>.txt``."""

    text: str
    tokens: tuple[str, ...] = ()  # "word/POS"
    start: float = 0.0  # seconds; 0 and 0 mean the whole clip
    end: float = 0.0
    origin: str = ""  # where the caption came from (ours; not stored in the .txt line)

    @property
    def whole_clip(self) -> bool:
        return self.start == 0.0 and self.end == 0.0

    def to_line(self) -> str:
        text = self.text.replace("#", " ").replace("\n", " ").strip()
        return f"{text}#{' '.join(self.tokens)}#{_fmt(self.start)}#{_fmt(self.end)}"

    @classmethod
    def from_line(cls, line: str, where: str = "texts") -> Caption:
        parts = line.rstrip("\r\n").split("#")
        if len(parts) < 4:
            raise DatasetError(f"{where}: expected 'caption#tokens#start#end', got {line.strip()!r}")
        text, tokens, start, end = "#".join(parts[:-3]), parts[-3], parts[-2], parts[-1]
        try:
            s = 0.0 if start.strip().lower() in ("", "nan") else float(start)
            e = 0.0 if end.strip().lower() in ("", "nan") else float(end)
        except ValueError:
            raise DatasetError(f"{where}: start/end {start!r}/{end!r} are not numbers") from None
        return cls(text=text.strip(), tokens=tuple(tokens.split()), start=s, end=e)


def _fmt(x: float) -> str:
    return repr(float(x))


@dataclass
class Item:
    """A training/evaluation item: a motion (possibly a caption's sub-span) and its captions."""

    name: str  # clip id, or "<span>_<id>" for sub-caption crops (as T2M-GPT names them)
    clip_id: str
    motion: np.ndarray  # (T, D) float32 features
    captions: list[Caption]


def detect_skeleton(root: Path) -> str:
    """The skeleton of a folder without ``dataset.json``, from its data (not its name): the width
    of ``Mean.npy``, else of the first ``new_joint_vecs/*.npy`` (263: HumanML3D's SMPL-22, 251: KIT-ML)."""
    by_width = {s.feature_dim: s.name for s in SKELETONS.values()}
    source = root / "Mean.npy"
    if not source.is_file():
        source = next(iter(sorted((root / "new_joint_vecs").glob("*.npy"))), None)
        if source is None:
            raise DatasetError(f"{root}: no dataset.json, Mean.npy or new_joint_vecs/*.npy to tell the skeleton from")
    try:
        shape = np.load(source, mmap_mode="r", allow_pickle=False).shape
    except (ValueError, OSError) as exc:
        raise DatasetError(f"{source}: not a plain .npy array ({exc})") from None
    width = shape[-1] if shape else None
    if width not in by_width:
        known = ", ".join(f"{w} ({n})" for w, n in by_width.items())
        raise DatasetError(f"{source}: feature width {width} matches no known skeleton ({known}); add a dataset.json")
    return by_width[width]


class HumanML3DFolder:
    """Read access to a dataset folder in HumanML3D layout."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset folder not found")
        if not (self.root / "new_joint_vecs").is_dir():
            raise DatasetError(f"{self.root}: not a HumanML3D-layout dataset (no new_joint_vecs/ folder)")
        info_path = self.root / "dataset.json"
        if info_path.is_file():
            self.info = DatasetInfo.from_file(info_path)
        else:  # an upstream HumanML3D / KIT-ML folder: the skeleton follows from the feature width
            skeleton = get_skeleton(detect_skeleton(self.root))
            name = self.root.name
            self.info = DatasetInfo(name=name, skeleton=skeleton.name, fps=skeleton.fps, source=name)
        self.skeleton = get_skeleton(self.info.skeleton)

    # --- ids and files -------------------------------------------------------------
    def ids(self, split: str) -> list[str]:
        path = self.root / f"{split}.txt"
        if not path.is_file():
            raise DatasetError(f"{path}: split file not found")
        return [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]

    def has_split(self, split: str) -> bool:
        return (self.root / f"{split}.txt").is_file()

    def motion_path(self, clip_id: str) -> Path:
        return self.root / "new_joint_vecs" / f"{clip_id}.npy"

    def load_motion(self, clip_id: str) -> np.ndarray:
        path = self.motion_path(clip_id)
        if not path.is_file():
            raise DatasetError(f"{path}: motion file not found")
        motion = np.load(path, allow_pickle=False)
        dim = self.skeleton.feature_dim
        if motion.ndim != 2 or motion.shape[1] != dim:
            raise DatasetError(f"{path}: expected (T, {dim}) features, got shape {motion.shape}")
        return motion.astype(np.float32, copy=False)

    def load_joints(self, clip_id: str) -> np.ndarray:
        path = self.root / "new_joints" / f"{clip_id}.npy"
        if not path.is_file():
            raise DatasetError(f"{path}: joints file not found")
        return np.load(path, allow_pickle=False)

    def load_captions(self, clip_id: str) -> list[Caption]:
        path = self.root / "texts" / f"{clip_id}.txt"
        if not path.is_file():
            raise DatasetError(f"{path}: caption file not found")
        lines = path.read_text(encoding="utf-8").splitlines()
        return [Caption.from_line(line, where=str(path)) for line in lines if line.strip()]

    def mean_std(self) -> tuple[np.ndarray, np.ndarray]:
        try:
            mean = np.load(self.root / "Mean.npy", allow_pickle=False).astype(np.float32)
            std = np.load(self.root / "Std.npy", allow_pickle=False).astype(np.float32)
        except FileNotFoundError as exc:
            raise DatasetError(f"{self.root}: Mean.npy/Std.npy missing ({exc.filename})") from None
        dim = self.skeleton.feature_dim
        if mean.shape != (dim,) or std.shape != (dim,):
            raise DatasetError(f"{self.root}: Mean/Std must have shape ({dim},), got {mean.shape} and {std.shape}")
        return mean, std

    # --- items as the reference datasets build them ------------------------------
    def items(self, split: str, *, min_frames: int | None = None, max_frames: int = MAX_ITEM_FRAMES) -> Iterator[Item]:
        """Yield items of ``split``: whole clips with their whole-clip captions, and one item per
        sub-span caption (T2M-GPT's ``dataset_TM_eval``). Clips whose files are missing are skipped,
        as the reference loaders do."""
        min_frames = self.skeleton.min_frames if min_frames is None else min_frames
        fps = self.info.fps
        for clip_id in self.ids(split):
            try:
                motion = self.load_motion(clip_id)
                captions = self.load_captions(clip_id)
            except DatasetError:
                continue
            whole = []
            for k, cap in enumerate(captions):
                if cap.whole_clip:
                    whole.append(cap)
                    continue
                span = motion[int(cap.start * fps) : int(cap.end * fps)]
                if min_frames <= len(span) < max_frames:
                    yield Item(f"{k}_{clip_id}", clip_id, span, [dataclasses.replace(cap, start=0.0, end=0.0)])
            if whole and min_frames <= len(motion) < max_frames:
                yield Item(clip_id, clip_id, motion, whole)


class DatasetWriter:
    """Write a dataset folder atomically: everything goes to a temporary sibling folder,
    which replaces ``root`` only when :meth:`finish` succeeds."""

    def __init__(self, root: str | os.PathLike, info: DatasetInfo, *, overwrite: bool = False) -> None:
        self.root = Path(root)
        if self.root.exists() and not overwrite:
            raise DatasetError(f"{self.root}: already exists (pass overwrite to replace it)")
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self.info = info
        self.skeleton = get_skeleton(info.skeleton)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.root.name}.", dir=self.root.parent))
        for sub in ("new_joint_vecs", "new_joints", "texts"):
            (self.tmp / sub).mkdir()
        self.splits: dict[str, list[str]] = {s: [] for s in SPLITS}
        self._train_features: list[np.ndarray] = []
        self._all_features: list[np.ndarray] = []

    def add(
        self, clip_id: str, features: np.ndarray, joints: np.ndarray, captions: Iterable[Caption], split: str
    ) -> None:
        if split not in self.splits:
            raise DatasetError(f"split {split!r} must be one of {SPLITS}")
        if not clip_id or "/" in clip_id or clip_id in ("..", "."):
            raise DatasetError(f"clip id {clip_id!r} is not a valid file name")
        dim = self.skeleton.feature_dim
        if features.ndim != 2 or features.shape[1] != dim or not np.isfinite(features).all():
            raise DatasetError(f"clip {clip_id}: features must be finite (T, {dim}), got {features.shape}")
        captions = list(captions)
        if not captions:
            raise DatasetError(f"clip {clip_id}: needs at least one caption")
        np.save(self.tmp / "new_joint_vecs" / f"{clip_id}.npy", features.astype(np.float32))
        np.save(self.tmp / "new_joints" / f"{clip_id}.npy", joints.astype(np.float32))
        text = "\n".join(c.to_line() for c in captions) + "\n"
        (self.tmp / "texts" / f"{clip_id}.txt").write_text(text, encoding="utf-8")
        self.splits[split].append(clip_id)
        self._all_features.append(features)
        if split == "train":
            self._train_features.append(features)

    def finish(self, extra_files: dict[str, str] | None = None) -> Path:
        """Write splits, Mean/Std (from the train split) and dataset.json, then move into place."""
        from mdd_core.representation import mean_std  # the feature code owns the group averaging

        try:
            for split, ids in self.splits.items():
                (self.tmp / f"{split}.txt").write_text("".join(f"{i}\n" for i in ids), encoding="utf-8")
            train_val = self.splits["train"] + self.splits["val"]
            (self.tmp / "train_val.txt").write_text("".join(f"{i}\n" for i in train_val), encoding="utf-8")
            all_ids = train_val + self.splits["test"]
            (self.tmp / "all.txt").write_text("".join(f"{i}\n" for i in all_ids), encoding="utf-8")
            stats_source = self._train_features or self._all_features
            if not stats_source:
                raise DatasetError(f"{self.root}: no clips were added")
            mean, std = mean_std(np.concatenate(stats_source, axis=0), skeleton=self.info.skeleton)
            np.save(self.tmp / "Mean.npy", mean.astype(np.float32))
            np.save(self.tmp / "Std.npy", std.astype(np.float32))
            atomic_write_text(self.tmp / "dataset.json", self.info.to_json())
            for name, content in (extra_files or {}).items():
                atomic_write_text(self.tmp / name, content)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self.tmp, 0o777 & ~umask)  # mkdtemp makes it 0700; a dataset follows the umask as files do
            if self.root.exists():
                old = self.root.with_name(f".{self.root.name}.old")
                if old.exists():
                    shutil.rmtree(old)
                os.replace(self.root, old)
                os.replace(self.tmp, self.root)
                shutil.rmtree(old)
            else:
                os.replace(self.tmp, self.root)
        except BaseException:
            self.abort()
            raise
        return self.root

    def abort(self) -> None:
        if self.tmp.exists():
            shutil.rmtree(self.tmp, ignore_errors=True)
