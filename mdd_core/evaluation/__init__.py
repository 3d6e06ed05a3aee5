"""Evaluation: the standard metrics (``metrics``, numpy only), Guo et al.'s evaluator (``evaluator``),
its word vectors and POS one-hots (``words``) and offline POS tagging of captions (``pos``).

Submodules are imported by their users; ``import mdd_core.evaluation.metrics`` does not load torch.
"""
