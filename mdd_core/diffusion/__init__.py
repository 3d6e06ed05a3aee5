"""Discrete diffusion over motion tokens: the schedule (math only) and the denoiser network."""
