"""Peer models on MDD's VQ tokens and text conditioning (issue 18): an autoregressive GPT in the style of
T2M-GPT (``ar``) and a masked bidirectional transformer in the style of MoMask's base layer (``masked``).

Both are written here from the papers' descriptions, with the denoiser's attention blocks
(``blocks.py``), the same frozen MiniLM states and a trainable HSA head of their own, the default
denoiser's width and depth, and the same pipeline interface (``pipeline.py``) so ``mdd eval`` and the
latency benchmark treat them like MDD. ``mdd train-peer`` trains them (``train.py``).
"""
