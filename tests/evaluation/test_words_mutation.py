"""Damaged vocabulary pickles: thousands of mutated files, every one loaded or refused in one line."""

import pickle
import random
import time

import pytest

from mdd_core.errors import CheckpointError
from mdd_core.evaluation.words import restricted_pickle_load

WORDS = ["sos", "eos", "unk", "walk", "forward", "a", "person", "jumps", "left", "slowly"]
SEEDS = [
    pickle.dumps(WORDS, protocol=2),
    pickle.dumps({w: i for i, w in enumerate(WORDS)}, protocol=2),
    pickle.dumps({w: i for i, w in enumerate(WORDS)}, protocol=4),
    pickle.dumps([WORDS, (1, 2.5, None, True), {"x": b"\x00\xff", "n": 2**70}], protocol=5),
]
MUTANTS = 3000


def _mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    kind = rng.randrange(4)
    if kind == 0:  # flip a few bytes
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif kind == 1:  # cut short
        del b[rng.randrange(len(b)):]
    elif kind == 2:  # insert random bytes (new opcodes, huge lengths)
        pos = rng.randrange(len(b) + 1)
        b[pos:pos] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 9)))
    else:  # a huge length field right after an opcode
        pos = rng.randrange(len(b))
        b[pos + 1:pos + 9] = rng.choice([b"\xff" * 8, (2**62).to_bytes(8, "little"), (2**31 - 1).to_bytes(4, "little")])
    return bytes(b)


@pytest.mark.slow  # thousands of mutated pickles, 1-5 s
def test_mutated_pickles_load_or_give_one_line_errors(tmp_path):
    rng = random.Random(0)
    path = tmp_path / "our_vab_words.pkl"
    outcomes = {"loaded": 0, "refused": 0}
    start = time.perf_counter()
    for i in range(MUTANTS):
        path.write_bytes(_mutate(SEEDS[i % len(SEEDS)], rng))
        try:
            restricted_pickle_load(path)
            outcomes["loaded"] += 1
        except CheckpointError as exc:  # anything else fails the test
            message = str(exc)
            assert message.startswith(f"{path}: refused or unreadable pickle") and "\n" not in message, message
            outcomes["refused"] += 1
    elapsed = time.perf_counter() - start
    assert outcomes["refused"] > MUTANTS // 2 and outcomes["loaded"] > 0, outcomes
    assert elapsed < 60, f"{MUTANTS} mutants took {elapsed:.1f} s"
