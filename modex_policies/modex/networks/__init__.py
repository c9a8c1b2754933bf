"""Network layer of MoDex: point encoder, context encoder, conditional 1D U-Net."""

from modex_policies.modex.networks.encoders import ContextEncoder, PointNetEncoder
from modex_policies.modex.networks.unet import ConditionalUnet1D

__all__ = ["ConditionalUnet1D", "ContextEncoder", "PointNetEncoder"]
