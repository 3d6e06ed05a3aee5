"""The one training loop shared by every trainer (VQ-VAE, denoiser, evaluator, captioner)."""
