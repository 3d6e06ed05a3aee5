"""Motion VQ-VAE (T2M-GPT's tokenizer): model, quantizer, losses, training and tokenisation."""

from mdd_core.vq.model import PAD_TOKEN, VQVAE, VQVAEConfig
from mdd_core.vq.quantizer import QuantizeEMAReset

__all__ = ["PAD_TOKEN", "VQVAE", "QuantizeEMAReset", "VQVAEConfig"]
