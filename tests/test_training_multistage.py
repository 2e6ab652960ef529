"""Multistage backpropagation gives the gradients of a single pass."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from vinelpr.losses import Matryoshka, TruncatedSmoothAP
from vinelpr.training import compute_gradients
from vinelpr.training.multistage import preserved_norm_statistics

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class Toy(nn.Module):
    """Per-sample MLP (no batch statistics); optional dropout."""

    def __init__(self, dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(5, 16), nn.LayerNorm(16), nn.GELU(), nn.Dropout(dropout), nn.Linear(16, 8)
        )

    def forward(self, batch: dict) -> dict:
        return {"global": self.net(batch["x"])}


def _masks(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    place = torch.arange(n) // 2
    distance = (place[:, None] - place[None, :]).abs()
    eye = torch.eye(n, dtype=torch.bool)
    return (distance == 0) & ~eye, distance >= 2


def _grads(model: nn.Module) -> list[torch.Tensor]:
    return [p.grad.clone() for p in model.parameters()]


def _loss() -> nn.Module:
    return Matryoshka(TruncatedSmoothAP(tau=0.1), dims=(4, 8), weights=(1.0, 0.5))


def test_multistage_equals_one_pass_over_the_whole_batch() -> None:
    torch.manual_seed(0)
    model = Toy().double()
    x = torch.randn(12, 5, dtype=torch.float64)
    pos, neg = _masks(12)
    single = compute_gradients(model, [{"x": x}], _loss(), pos, neg, multistage=False)
    expected = _grads(model)
    model.zero_grad()
    chunks = [{"x": x[:5]}, {"x": x[5:9]}, {"x": x[9:]}]
    staged = compute_gradients(model, chunks, _loss(), pos, neg, multistage=True)
    for a, b in zip(_grads(model), expected, strict=True):
        assert torch.allclose(a, b, atol=1e-12, rtol=1e-10)
    assert staged.loss == pytest.approx(single.loss, abs=1e-12)
    assert torch.allclose(staged.embeddings, single.embeddings)
    assert staged.stats["active_fraction"] == single.stats["active_fraction"]


def test_a_batch_in_one_chunk_takes_a_single_pass() -> None:
    """Multistage on one chunk would forward it twice for the same gradient."""
    torch.manual_seed(2)
    model = Toy().double()
    forwards = []
    model.net.register_forward_hook(lambda *_: forwards.append(1))
    x = torch.randn(10, 5, dtype=torch.float64)
    pos, neg = _masks(10)
    compute_gradients(model, [{"x": x}], _loss(), pos, neg, multistage=False)
    expected = _grads(model)
    model.zero_grad()
    forwards.clear()
    compute_gradients(model, [{"x": x}], _loss(), pos, neg, multistage=True)
    assert len(forwards) == 1
    for a, b in zip(_grads(model), expected, strict=True):
        assert torch.equal(a, b)


def test_multistage_replays_dropout_masks() -> None:
    torch.manual_seed(1)
    model = Toy(dropout=0.5).double().train()
    x = torch.randn(8, 5, dtype=torch.float64)
    pos, neg = _masks(8)
    chunks = [{"x": x[:3]}, {"x": x[3:]}]
    torch.manual_seed(42)
    compute_gradients(model, chunks, _loss(), pos, neg, multistage=False)
    expected, state_after_single = _grads(model), torch.get_rng_state()
    model.zero_grad()
    torch.manual_seed(42)
    compute_gradients(model, chunks, _loss(), pos, neg, multistage=True)
    for a, b in zip(_grads(model), expected, strict=True):
        assert torch.allclose(a, b, atol=1e-12)
    assert torch.equal(torch.get_rng_state(), state_after_single)  # same draws consumed


def _sparse_inputs(count: int, seed: int) -> list:
    from vinelpr.preprocess.backbone import ModelInput

    rng = np.random.default_rng(seed)
    items = []
    for i in range(count):
        place = rng.normal(size=(40, 3)) * [6, 6, 1] + (i // 2) * 3.0
        coords = np.unique(np.floor(place).astype(np.int32), axis=0)
        items.append(ModelInput("sparse", coords=coords, feats=np.ones((len(coords), 1), "f4")))
    return items


def test_sparse_backbone_multistage_matches_chunked_single_pass() -> None:
    """With batch norm in training mode a chunk's statistics are its own: multistage
    equals a single pass over the same chunks, and running statistics move once."""
    from vinelpr.models import build_model, collate_inputs

    torch.manual_seed(3)
    model = build_model(
        "minkunext_vine",
        stem_channels=4,
        encoder_channels=[4, 8, 8, 8],
        decoder_channels=8,
        descriptor_dim=8,
        conv0_kernel_size=3,
    ).train()
    items = _sparse_inputs(8, seed=4)
    chunks = [collate_inputs(items[:4]), collate_inputs(items[4:])]
    pos, neg = _masks(8)
    start = {k: v.clone() for k, v in model.state_dict().items()}

    compute_gradients(model, chunks, _loss(), pos, neg, multistage=False)
    expected = _grads(model)
    stats_single = {k: v.clone() for k, v in model.state_dict().items()}

    model.load_state_dict(start)
    model.zero_grad()
    compute_gradients(model, chunks, _loss(), pos, neg, multistage=True)
    for a, b in zip(_grads(model), expected, strict=True):
        assert torch.allclose(a, b, atol=1e-6, rtol=1e-5)
    for key, value in model.state_dict().items():  # BN running stats updated exactly once
        assert torch.allclose(value.float(), stats_single[key].float(), atol=1e-6), key


def test_preserved_norm_statistics_restores_running_buffers() -> None:
    bn = nn.BatchNorm1d(3).train()
    before = (bn.running_mean.clone(), bn.running_var.clone(), bn.num_batches_tracked.clone())
    with preserved_norm_statistics(bn):
        bn(torch.randn(10, 3) + 5)
        assert not torch.equal(bn.running_mean, before[0])
    after = (bn.running_mean, bn.running_var, bn.num_batches_tracked)
    assert all(torch.equal(a, b) for a, b in zip(after, before, strict=True))
