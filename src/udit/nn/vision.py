"""Camera encoders: per-camera CNN -> spatial-softmax keypoints -> linear, plus proprioception.

Images arrive as robomimic stores them, uint8 ``[B, To, H, W, 3]``; low-dim keys arrive normalised.
Training crops at random, evaluation crops the centre (Diffusion Policy's augmentation).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import Tensor, nn

from udit.errors import ArgumentError, UditError
from udit.nn.encoders import concat_obs
from udit.registry import register
from udit.shapes import is_image


class SpatialSoftmax(nn.Module):
    """Feature map [B, C, H, W] -> expected (x, y) image coordinates of K learned keypoints [B, 2K]."""

    def __init__(self, channels: int, height: int, width: int, num_keypoints: int = 32) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(channels, num_keypoints, kernel_size=1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], dim=-1), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        attention = self.keypoints(x).flatten(2).softmax(dim=-1)  # [B, K, H*W]
        return (attention @ self.grid).flatten(1)


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with 16 channels per group: batch statistics would differ between training and rollouts."""
    return nn.GroupNorm(max(1, channels // 16), channels)


def load_weights(net: nn.Module, weights: str, strict: bool = True) -> None:
    """Load a local state dict into a trunk (nothing is ever downloaded, and nothing is unpickled).

    Not strict, the keys GroupNorm has no place for are dropped: BatchNorm's running statistics and
    a classifier head.
    """
    path = Path(weights)
    if not path.is_file():
        raise ArgumentError(f"`obs_encoder_kwargs.weights` {path}: no such file")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not strict:
        state = {k: v for k, v in state.items() if "running_" not in k and "num_batches" not in k and "fc." not in k}
    try:
        net.load_state_dict(state, strict=strict)
    except RuntimeError as e:
        raise ArgumentError(f"`obs_encoder_kwargs.weights` {path}: does not fit the trunk "
                        f"({str(e).splitlines()[0]})") from None


def resnet18_trunk(weights: str | None = None) -> nn.Module:
    """torchvision's ResNet-18 up to its last conv stage, GroupNorm instead of BatchNorm.

    ``weights``: a torchvision ResNet-18 state dict; BatchNorm statistics and the classifier are dropped.
    """
    from torchvision.models import resnet18

    net = resnet18(weights=None, norm_layer=group_norm)
    if weights:
        load_weights(net, weights, strict=False)
    return nn.Sequential(*list(net.children())[:-2])


def small_cnn_trunk(weights: str | None = None) -> nn.Module:
    """Four stride-2 conv layers with GroupNorm: a CPU-sized stand-in for ResNet-18.

    ``weights``: a state dict of this trunk (e.g. from a trained policy's encoder), loaded strictly.
    """
    layers, channels = [], 3
    for out in (32, 64, 128, 128):
        layers += [nn.Conv2d(channels, out, 3, stride=2, padding=1), group_norm(out), nn.Mish()]
        channels = out
    net = nn.Sequential(*layers)
    if weights:
        load_weights(net, weights)
    return net


class Crop(nn.Module):
    """Random crop while training, centre crop otherwise; [N, C, H, W] -> [N, C, size, size]."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size

    def forward(self, x: Tensor) -> Tensor:
        H, W = x.shape[-2:]
        if self.size >= min(H, W):
            return x
        if not self.training:
            top, left = (H - self.size) // 2, (W - self.size) // 2
            return x[..., top : top + self.size, left : left + self.size]
        top = torch.randint(0, H - self.size + 1, (x.shape[0],), device=x.device)
        left = torch.randint(0, W - self.size + 1, (x.shape[0],), device=x.device)
        offsets = torch.arange(self.size, device=x.device)
        rows = (top[:, None] + offsets)[:, None, :, None].expand(-1, x.shape[1], -1, W)
        x = x.gather(2, rows)
        cols = (left[:, None] + offsets)[:, None, None, :].expand(-1, x.shape[1], self.size, -1)
        return x.gather(3, cols)


class CameraEncoder(nn.Module):
    """One camera: crop -> CNN trunk -> spatial softmax -> linear feature."""

    def __init__(self, trunk: nn.Module, image_size: int, crop: int, feature_dim: int, num_keypoints: int) -> None:
        super().__init__()
        self.crop = Crop(crop)
        self.trunk = trunk
        with torch.no_grad():
            _, channels, h, w = trunk(torch.zeros(1, 3, min(crop, image_size), min(crop, image_size))).shape
        self.pool = SpatialSoftmax(channels, h, w, num_keypoints)
        self.proj = nn.Linear(2 * num_keypoints, feature_dim)

    def forward(self, images: Tensor) -> Tensor:
        """uint8 or [0, 1] float images [N, H, W, 3] -> features [N, feature_dim]."""
        x = images.permute(0, 3, 1, 2).float()
        if images.dtype == torch.uint8:
            x = x / 255.0
        return self.proj(self.pool(self.trunk(self.crop(x))))


class MultiCameraEncoder(nn.Module):
    """Every image key through its own camera encoder, concatenated with the low-dim keys, per step."""

    trunk = staticmethod(resnet18_trunk)

    def __init__(
        self, obs_shapes: dict[str, list[int]], feature_dim: int = 64, crop: int = 76, num_keypoints: int = 32,
        weights: str | None = None,
    ) -> None:
        super().__init__()
        self.keys = list(obs_shapes)
        self.image_keys = [k for k, s in obs_shapes.items() if is_image(s)]
        self.lowdim_keys = [k for k in self.keys if k not in self.image_keys]
        if not self.image_keys:
            raise UditError(f"obs_encoder needs at least one image key (H, W, 3); got {list(obs_shapes)}")
        self.cameras = nn.ModuleDict({
            k: CameraEncoder(self.trunk(weights), obs_shapes[k][0], crop, feature_dim, num_keypoints)
            for k in self.image_keys
        })
        self.output_dim = feature_dim * len(self.image_keys) + sum(math.prod(obs_shapes[k]) for k in self.lowdim_keys)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        B, To = obs[self.image_keys[0]].shape[:2]
        features = [self.cameras[k](obs[k].flatten(0, 1)).view(B, To, -1) for k in self.image_keys]
        if self.lowdim_keys:
            features.append(concat_obs(obs, self.lowdim_keys))
        return torch.cat(features, dim=-1)


@register("obs_encoder", "resnet18")
class ResNet18Encoder(MultiCameraEncoder):
    """Diffusion Policy's image encoder: ResNet-18 (GroupNorm, 32 keypoints) per camera."""


@register("obs_encoder", "small_cnn")
class SmallCNNEncoder(MultiCameraEncoder):
    """The same pipeline with a four-layer CNN per camera, for image policies on a CPU."""

    trunk = staticmethod(small_cnn_trunk)

