"""Camera encoders: GroupNorm ResNet-18, spatial-softmax keypoints, crops, and image policies."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from udit import registry
from udit.nn.vision import Crop, SpatialSoftmax
from udit.policy import DiffusionPolicy

SHAPES = {"agentview_image": [32, 32, 3], "robot0_eye_in_hand_image": [32, 32, 3], "robot0_eef_pos": [3]}


def images(batch: int = 2, steps: int = 2, size: int = 32) -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    obs = {k: torch.randint(0, 256, (batch, steps, size, size, 3), dtype=torch.uint8) for k in SHAPES if "image" in k}
    return {**obs, "robot0_eef_pos": torch.randn(batch, steps, 3)}


def test_spatial_softmax_finds_the_hot_pixel() -> None:
    pool = SpatialSoftmax(channels=1, height=5, width=5, num_keypoints=1)
    nn.init.ones_(pool.keypoints.weight)
    nn.init.zeros_(pool.keypoints.bias)
    x = torch.zeros(1, 1, 5, 5)
    x[0, 0, 4, 0] = 50.0  # bottom-left
    assert torch.allclose(pool(x), torch.tensor([[-1.0, 1.0]]), atol=1e-3)


def test_crop_is_random_in_training_and_central_in_eval() -> None:
    crop = Crop(4)
    x = torch.arange(2 * 36, dtype=torch.float32).view(2, 1, 6, 6).repeat(8, 1, 1, 1)
    crop.eval()
    assert torch.equal(crop(x), x[..., 1:5, 1:5])
    crop.train()
    torch.manual_seed(0)
    out = crop(x)
    assert out.shape == (16, 1, 4, 4)
    assert len({tuple(o.flatten()[:1].tolist()) for o in out}) > 1  # different offsets per image
    # Every crop is a contiguous 4 x 4 window of its own image.
    for o, img in zip(out, x):
        r, c = divmod(int((o[0, 0, 0] - img[0, 0, 0]).item()), 6)
        assert torch.equal(o, img[:, r : r + 4, c : c + 4])


@pytest.mark.parametrize("name", ["resnet18", "small_cnn"])
def test_camera_encoders_use_groupnorm_and_one_trunk_per_camera(name: str) -> None:
    encoder = registry.build("obs_encoder", name, obs_shapes=SHAPES, feature_dim=16, crop=28)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in encoder.modules())
    assert any(isinstance(m, nn.GroupNorm) for m in encoder.modules())
    assert set(encoder.cameras) == {"agentview_image", "robot0_eye_in_hand_image"}
    out = encoder.eval()(images())
    assert out.shape == (2, 2, 16 * 2 + 3) and encoder.output_dim == 35


def test_image_policy_learns_and_acts() -> None:
    policy = DiffusionPolicy(obs_encoder="small_cnn", obs_shapes=SHAPES, width=16, head_dim=8, horizon=16,
                             obs_feature_dim=16, warmup_steps=0)
    assert set(policy.normalizer.ranges) == {"action", "robot0_eef_pos"}  # images are not min/max scaled
    policy.normalizer.fit({"action": {"min": -torch.ones(7), "max": torch.ones(7)},
                           "robot0_eef_pos": {"min": -torch.ones(3), "max": torch.ones(3)}})
    batch = {"obs": images(), "action": torch.rand(2, 16, 7) * 2 - 1}
    loss = policy.loss(batch)
    loss.backward()
    assert all(p.grad is not None for p in policy.obs_encoder.parameters())
    assert policy.eval().predict_action(images(batch=1)).shape == (1, 8, 7)
