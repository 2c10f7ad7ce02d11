"""Policy heads (Diffusion Policy's conditional 1D UNet)."""

from .unet1d import ConditionalUnet1D

__all__ = ["ConditionalUnet1D"]
