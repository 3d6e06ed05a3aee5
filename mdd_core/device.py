"""Which device a command runs on when the user does not say: CUDA when this torch sees a GPU, else CPU."""

from __future__ import annotations

import torch


def default_device(requested: str | torch.device | None = None, *, argument: str = "--device") -> torch.device:
    """``requested`` ('cpu', 'cuda', 'cuda:N', 'gpu') checked, or CUDA when available, else CPU.

    A CUDA device this process cannot see is a ``ValueError`` naming ``argument``.
    """
    if requested is None or (isinstance(requested, str) and requested.strip().lower() in ("", "auto")):
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    text = str(requested).strip().lower()
    text = "cuda" + text[3:] if text.startswith("gpu") else text
    try:
        device = torch.device(text)
    except RuntimeError:
        raise ValueError(f"{argument} {requested!r}: expected 'cpu', 'cuda', 'cuda:N' or 'auto'") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{argument} {requested!r}: this torch {torch.__version__} sees no CUDA GPU; use 'cpu'")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"{argument} {requested!r}: only {torch.cuda.device_count()} CUDA device(s)")
    return device
