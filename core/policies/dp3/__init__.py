"""3D Diffusion Policy (DP3, Ze et al. 2024) for contract datasets: config, model, weights I/O."""

from .configuration import PRESETS, DP3Config, make_config
from .encoder import DP3Encoder, PointNetEncoderXYZ
from .modeling import DP3Policy, make_noise_scheduler
from .normalizer import MinMaxNormalizer
from .serialization import load_policy_dir, read_policy_json, save_policy
from .unet import ConditionalResidualBlock1D, ConditionalUnet1D

__all__ = [
    "PRESETS",
    "ConditionalResidualBlock1D",
    "ConditionalUnet1D",
    "DP3Config",
    "DP3Encoder",
    "DP3Policy",
    "MinMaxNormalizer",
    "PointNetEncoderXYZ",
    "load_policy_dir",
    "make_config",
    "make_noise_scheduler",
    "read_policy_json",
    "save_policy",
]
