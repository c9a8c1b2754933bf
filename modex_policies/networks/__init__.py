"""Network layer of MoDex: point encoder, context encoder, conditional 1D U-Net."""

from modex_policies.networks.encoders import ContextEncoder, PointNetEncoder
from modex_policies.networks.unet import ConditionalUnet1D

__all__ = ["ConditionalUnet1D", "ContextEncoder", "PointNetEncoder"]
