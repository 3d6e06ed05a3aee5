"""Project exceptions.

Every error names the input it is about and the problem, so that the CLI can
print it as one line (SPEC §14).
"""

from __future__ import annotations

import re

_LONG_WORD = re.compile(r"\S{61,}")


class MDDError(Exception):
    """Base class of the project's own errors."""


class MotionFormatError(MDDError, ValueError):
    """A motion file (BVH, ASF/AMC, npy) is malformed or unsupported.

    The message always starts with the file's path; ``line`` is 1-based when known. The problem
    is cut to ``MAX_PROBLEM`` characters: it may echo a token of the file, which can be megabytes.
    """

    MAX_PROBLEM = 400

    def __init__(self, path: str, problem: str, line: int | None = None) -> None:
        problem = _LONG_WORD.sub(lambda m: m.group(0)[:57] + "...", problem)  # an echoed 10 MB token
        if len(problem) > self.MAX_PROBLEM:
            problem = problem[: self.MAX_PROBLEM - 3] + "..."
        self.path = str(path)
        self.problem = problem
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")


class CheckpointError(MDDError, ValueError):
    """A model or checkpoint folder is missing files, foreign, corrupt or mismatched."""


class DatasetError(MDDError, ValueError):
    """A dataset folder does not follow the HumanML3D layout or its ``dataset.json``."""


class GenerationCancelled(MDDError):
    """A generation was cancelled (its progress callback returned False, or the user asked); nothing was produced."""
