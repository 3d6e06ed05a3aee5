"""Word vectors, POS one-hots and the caption tensors of Guo et al.'s text encoder (R§6.2).

Inputs are HumanML3D token lists (``"word/POS"``, from ``texts/*.txt`` or :mod:`.pos`).
:meth:`WordVectorizer.sentence` builds what the reference dataset feeds the evaluator:
``sos`` + up to 20 tokens + ``eos``, padded with ``unk`` to 22 rows, and the real length.

Vocabulary files, either format:

* Guo's GloVe folder: ``our_vab_data.npy`` (rows of 300-d vectors), ``our_vab_words.pkl``
  (list of words) and ``our_vab_idx.pkl`` (word -> row). The two ``.pkl`` files are
  pickles; they are read by :class:`RestrictedUnpickler`, which accepts only builtin
  containers and scalars and refuses every global.
* The project's own: ``vocab.json`` (a JSON list of words, row i = word i) or ``vocab.txt``
  (one word per line) next to ``vectors.npy``. :meth:`WordVectorizer.save` writes it, so a
  converted or project-trained vocabulary needs no pickle at all.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import pickletools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_write_text

POS_ENUMERATOR: dict[str, int] = {
    "VERB": 0, "NOUN": 1, "DET": 2, "ADP": 3, "NUM": 4, "AUX": 5, "PRON": 6, "ADJ": 7, "ADV": 8,
    "Loc_VIP": 9, "Body_VIP": 10, "Obj_VIP": 11, "Act_VIP": 12, "Desc_VIP": 13, "OTHER": 14,
}  # fmt: skip
NUM_POS = len(POS_ENUMERATOR)

# Words that get a "very important" class instead of their POS, checked in this order.
VIP_WORDS: dict[str, tuple[str, ...]] = {
    "Loc_VIP": ("left", "right", "clockwise", "counterclockwise", "anticlockwise", "forward", "back", "backward",
                "up", "down", "straight", "curve"),
    "Body_VIP": ("arm", "chin", "foot", "feet", "face", "hand", "mouth", "leg", "waist", "eye", "knee", "shoulder",
                 "thigh"),
    "Obj_VIP": ("stair", "dumbbell", "chair", "window", "floor", "car", "ball", "handrail", "baseball", "basketball"),
    "Act_VIP": ("walk", "run", "swing", "pick", "bring", "kick", "put", "squat", "throw", "hop", "dance", "jump",
                "turn", "stumble", "stop", "sit", "lift", "lower", "raise", "wash", "stand", "kneel", "stroll",
                "rub", "bend", "balance", "flap", "jog", "shuffle", "lean", "rotate", "spin", "spread", "climb"),
    "Desc_VIP": ("slowly", "carefully", "fast", "careful", "slow", "quickly", "happy", "angry", "sad", "happily",
                 "angrily", "sadly"),
}  # fmt: skip
_VIP_OF = {}
for _cls, _words in VIP_WORDS.items():
    for _w in _words:
        _VIP_OF.setdefault(_w, _cls)

SOS, EOS, UNK = "sos", "eos", "unk"
MAX_TEXT_LEN = 20  # tokens kept; the sentence has 2 more rows (sos, eos)


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickle only lists, dicts, tuples, sets, str, bytes, int, float, bool and None.

    Those types have their own pickle opcodes. Everything else (classes, functions, numpy
    scalars) reaches the unpickler through ``find_class``, the only door to running code
    while unpickling, so refusing every global there makes a hostile file inert.
    """

    def find_class(self, module: str, name: str):  # noqa: ANN201 - signature of the base class
        raise pickle.UnpicklingError(f"global '{module}.{name}' is not allowed (only builtin containers and scalars)")

    def persistent_load(self, pid):  # noqa: ANN001, ANN201
        raise pickle.UnpicklingError("persistent ids are not allowed")


def restricted_pickle_load(path: str | os.PathLike):  # noqa: ANN201 - any builtin container
    """Read a pickle of builtin containers/scalars only; anything else is a CheckpointError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: file not found")
    data = path.read_bytes()
    try:
        _check_opcodes(data)
        return RestrictedUnpickler(io.BytesIO(data)).load()
    except Exception as exc:  # noqa: BLE001 - a damaged file can raise anything (Attribute/Overflow/MemoryError...)
        detail = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path}: refused or unreadable pickle ({detail})") from None


def _check_opcodes(data: bytes) -> None:
    """Walk the opcodes before unpickling (nothing is built): a memo index or frame length beyond the
    file's own size is refused, since a few damaged bytes would make the unpickler allocate gigabytes
    for its memo. Globals are left to :meth:`RestrictedUnpickler.find_class`, which names them."""
    for op, arg, _pos in pickletools.genops(data):
        if isinstance(arg, int) and op.name in ("PUT", "BINPUT", "LONG_BINPUT", "GET", "BINGET", "LONG_BINGET",
                                                "FRAME") and not 0 <= arg <= len(data):
            raise pickle.UnpicklingError(f"{op.name} argument {arg} exceeds the file's {len(data)} bytes")


class WordVectorizer:
    """word -> vector and "word/POS" -> (vector, 15-way one-hot), as Guo's ``WordVectorizer``."""

    def __init__(self, words: Sequence[str], vectors: np.ndarray, source: str = "vocabulary") -> None:
        vectors = np.asarray(vectors)
        if vectors.ndim != 2 or len(vectors) != len(words):
            raise CheckpointError(f"{source}: {len(words)} words but vectors of shape {vectors.shape}")
        if not np.issubdtype(vectors.dtype, np.floating):
            raise CheckpointError(f"{source}: vectors must be floating point, got {vectors.dtype}")
        self.words = list(words)
        self.vectors = vectors.astype(np.float32)
        self.index = {w: i for i, w in enumerate(self.words)}
        for special in (SOS, EOS, UNK):
            if special not in self.index:
                raise CheckpointError(f"{source}: the vocabulary lacks the special word '{special}'")

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])

    def __len__(self) -> int:
        return len(self.words)

    def __contains__(self, word: str) -> bool:
        return word in self.index

    # -- files -----------------------------------------------------------------------------------

    @classmethod
    def load(cls, folder: str | os.PathLike, prefix: str = "our_vab") -> WordVectorizer:
        """Read Guo's GloVe folder (``<prefix>_data.npy`` + two .pkl) or ours (``vectors.npy`` + vocab)."""
        folder = Path(folder)
        if (folder / "vectors.npy").is_file():
            return cls._load_own(folder)
        if (folder / f"{prefix}_data.npy").is_file():
            return cls._load_guo(folder, prefix)
        raise CheckpointError(f"{folder}: no word vectors (expected vectors.npy + vocab.json, or {prefix}_data.npy)")

    @classmethod
    def _load_guo(cls, folder: Path, prefix: str) -> WordVectorizer:
        vectors = _load_npy(folder / f"{prefix}_data.npy")
        words = restricted_pickle_load(folder / f"{prefix}_words.pkl")
        idx_path = folder / f"{prefix}_idx.pkl"
        word2idx = restricted_pickle_load(idx_path)
        if not isinstance(words, list) or not all(isinstance(w, str) for w in words):
            raise CheckpointError(f"{folder / f'{prefix}_words.pkl'}: expected a list of words")
        if not isinstance(word2idx, dict) or not all(isinstance(i, int) for i in word2idx.values()):
            raise CheckpointError(f"{idx_path}: expected a dict word -> row")
        missing = [w for w in words if w not in word2idx]
        if missing:
            raise CheckpointError(f"{idx_path}: no row for {missing[:5]}")
        rows = np.array([word2idx[w] for w in words], dtype=np.int64)
        if len(rows) and (rows.min() < 0 or rows.max() >= len(vectors)):
            raise CheckpointError(f"{idx_path}: rows outside 0..{len(vectors) - 1}")
        return cls(words, vectors[rows], source=str(folder))

    @classmethod
    def _load_own(cls, folder: Path) -> WordVectorizer:
        vectors = _load_npy(folder / "vectors.npy")
        if (folder / "vocab.json").is_file():
            path = folder / "vocab.json"
            try:
                words = json.loads(path.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise CheckpointError(f"{path}: not valid JSON ({exc})") from None
            if not isinstance(words, list) or not all(isinstance(w, str) for w in words):
                raise CheckpointError(f"{path}: expected a JSON list of words (row i = word i)")
        elif (folder / "vocab.txt").is_file():
            path = folder / "vocab.txt"
            words = path.read_text(encoding="utf-8").splitlines()
        else:
            raise CheckpointError(f"{folder}: vectors.npy needs vocab.json or vocab.txt beside it")
        if len(set(words)) != len(words):
            raise CheckpointError(f"{path}: duplicate words")
        return cls(words, vectors, source=str(path))

    def save(self, folder: str | os.PathLike) -> None:
        """Write the project's format: ``vectors.npy`` (float32) and ``vocab.json`` (each file atomically)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / ".vectors.npy.tmp"
        with open(tmp, "wb") as f:
            np.save(f, self.vectors, allow_pickle=False)
        os.replace(tmp, folder / "vectors.npy")
        atomic_write_text(folder / "vocab.json", json.dumps(self.words, ensure_ascii=False) + "\n")

    # -- lookups ----------------------------------------------------------------------------------

    def pos_onehot(self, pos: str) -> np.ndarray:
        out = np.zeros(NUM_POS, dtype=np.float32)
        out[POS_ENUMERATOR.get(pos, POS_ENUMERATOR["OTHER"])] = 1.0
        return out

    def __getitem__(self, token: str) -> tuple[np.ndarray, np.ndarray]:
        """``"word/POS"`` -> (vector, one-hot). Known VIP words get their VIP class; unknown words -> unk, OTHER."""
        word, sep, pos = token.rpartition("/")
        if not sep:
            raise ValueError(f"token: expected 'word/POS', got {token!r}")
        if word not in self.index:
            return self.vectors[self.index[UNK]], self.pos_onehot("OTHER")
        return self.vectors[self.index[word]], self.pos_onehot(_VIP_OF.get(word, pos))

    def sentence(self, tokens: Sequence[str], max_text_len: int = MAX_TEXT_LEN) -> tuple[np.ndarray, np.ndarray, int]:
        """Tokens -> (word_embs (L+2, dim), pos_onehot (L+2, 15), sent_len), L = max_text_len.

        As the reference dataset: fewer than L tokens -> sos + tokens + eos, padded with unk
        (sent_len = tokens + 2); otherwise the first L tokens between sos and eos.
        """
        tokens = list(tokens)
        if len(tokens) < max_text_len:
            seq = [f"{SOS}/OTHER", *tokens, f"{EOS}/OTHER"]
            sent_len = len(seq)
            seq += [f"{UNK}/OTHER"] * (max_text_len + 2 - sent_len)
        else:
            seq = [f"{SOS}/OTHER", *tokens[:max_text_len], f"{EOS}/OTHER"]
            sent_len = len(seq)
        pairs = [self[t] for t in seq]
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]), sent_len

    def batch(self, token_lists: Sequence[Sequence[str]], max_text_len: int = MAX_TEXT_LEN):
        """Several sentences -> (B, L+2, dim), (B, L+2, 15), (B,) int64, in the given order."""
        if not token_lists:
            raise ValueError("token_lists: empty")
        out = [self.sentence(t, max_text_len) for t in token_lists]
        return (np.stack([o[0] for o in out]), np.stack([o[1] for o in out]),
                np.array([o[2] for o in out], dtype=np.int64))


def _load_npy(path: Path) -> np.ndarray:
    if not path.is_file():
        raise CheckpointError(f"{path}: file not found")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise CheckpointError(f"{path}: not a plain .npy array ({exc})") from None
