"""BatchNorm folded into its convolution gives the eval model's descriptors (within 1e-5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vinelpr.models import build_model, collate_inputs
from vinelpr.models.fold import fold_batchnorm
from vinelpr.preprocess.backbone import preprocess_cloud
from vinelpr.sparse import BatchNorm

SMALL = {
    "minkunext_vine": {"stem_channels": 8, "encoder_channels": [8, 16, 16, 32],
                       "decoder_channels": 32, "descriptor_dim": 32},
    "minkunext": {"stem_channels": 8, "encoder_channels": [8, 16, 16, 32],
                  "decoder_channels": [32, 32, 32], "descriptor_dim": 32},
    "minkloc3dv2": {"planes": [16, 32, 16, 8], "descriptor_dim": 32},
}  # fmt: skip


def _trained_statistics(model: torch.nn.Module, seed: int) -> None:
    """Non-trivial BatchNorm statistics and affine parameters, as training leaves them."""
    generator = torch.Generator().manual_seed(seed)
    for module in model.modules():
        if isinstance(module, BatchNorm):
            n = module.num_features
            module.running_mean.copy_(torch.randn(n, generator=generator) * 0.3)
            module.running_var.copy_(torch.rand(n, generator=generator) * 2 + 0.2)
            module.weight.data.copy_(torch.randn(n, generator=generator) * 0.5 + 1)
            module.bias.data.copy_(torch.randn(n, generator=generator) * 0.2)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_folded_model_matches_the_eval_model(name: str) -> None:
    torch.manual_seed(0)
    model = build_model(name, **SMALL[name])
    _trained_statistics(model, seed=1)
    model.eval()
    rng = np.random.default_rng(2)
    clouds = [rng.uniform(-25, 25, (3000, 4)).astype(np.float32) for _ in range(3)]
    batch = collate_inputs([preprocess_cloud(c, model.input_config()) for c in clouds])
    folded, count = fold_batchnorm(model)
    norms = sum(isinstance(m, BatchNorm) for m in model.modules())
    left = sum(isinstance(m, BatchNorm) for m in folded.modules())
    assert count > 0 and left == norms - count
    with torch.inference_mode():
        expected = model(batch)["global"]
        got = folded(batch)["global"]
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert any(isinstance(m, BatchNorm) for m in model.modules())  # the original is kept


def test_minkunext_vine_folds_every_bn_after_a_convolution() -> None:
    model = build_model("minkunext_vine", **SMALL["minkunext_vine"]).eval()
    folded, count = fold_batchnorm(model)
    # conv0, four downsampling convolutions, the up4 transposed convolution and the
    # 1x1 shortcut BatchNorms of the blocks whose width changes
    assert count == sum(isinstance(m, BatchNorm) for m in model.modules())
    assert not any(isinstance(m, BatchNorm) for m in folded.modules())
