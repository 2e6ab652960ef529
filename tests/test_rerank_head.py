"""The re-ranking head: sizes, costs, inputs, scoring and its file format."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from vinelpr.rerank import HeadFileError, RerankHead, load_head, save_head
from vinelpr.rerank.checkpoint import HEAD_FORMAT
from vinelpr.retrieval import RetrievalError

PAPER_TABLE = [
    (("q", "d"), 115_073, 114_752, 57_376),
    (("q", "d", "q*d"), 164_225, 163_904, 81_952),
    (("q", "d", "q-d"), 164_225, 163_904, 81_952),
    (("q", "d", "q-d", "q*d"), 213_377, 213_056, 106_528),
]


def counted_linear_macs(head: RerankHead) -> int:
    """Multiply-accumulates per pair measured with forward hooks on the linear layers."""
    total = 0

    def hook(module, args, output):
        nonlocal total
        total += args[0].shape[-1] * output.shape[-1]

    handles = [m.register_forward_hook(hook) for m in head.modules() if isinstance(m, nn.Linear)]
    head(torch.zeros(1, head.descriptor_dim), torch.zeros(1, head.descriptor_dim))
    for handle in handles:
        handle.remove()
    return total


@pytest.mark.parametrize(("inputs", "params", "flops", "macs"), PAPER_TABLE)
def test_parameters_and_macs_match_the_paper(inputs, params, flops, macs):
    head = RerankHead(descriptor_dim=192, inputs=inputs)
    cost = head.complexity()
    assert cost.params == params == sum(p.numel() for p in head.parameters())
    assert cost.flops == flops == counted_linear_macs(head)
    assert cost.macs == macs


def test_inputs_are_validated_and_canonical():
    assert RerankHead(inputs=("q*d", "d", "q")).inputs == ("q", "d", "q*d")
    for bad in [("q",), ("q", "d", "q+d"), ("q", "d", "d"), ("d", "q-d")]:
        with pytest.raises(RetrievalError, match="including 'q' and 'd'"):
            RerankHead(inputs=bad)


def test_features_are_the_named_blocks():
    head = RerankHead(descriptor_dim=3, inputs=("q", "d", "q-d", "q*d"))
    q = torch.tensor([[1.0, 2.0, 3.0]])
    d = torch.tensor([[0.5, -1.0, 2.0]])
    expected = torch.cat([q, d, q * d, q - d], dim=1)
    torch.testing.assert_close(head.features(q, d), expected)
    with pytest.raises(RetrievalError, match="equal shape"):
        head.features(q, d[:, :2])


def test_forward_shapes_and_scores():
    torch.manual_seed(0)
    head = RerankHead(descriptor_dim=8)
    q, d = torch.randn(5, 8), torch.randn(5, 8)
    assert head(q, d).shape == (5,)
    candidates = np.random.default_rng(0).normal(size=(5, 4, 8)).astype(np.float32)
    probs = head.score_candidates(q.numpy(), candidates)
    assert probs.shape == (5, 4)
    expected = torch.sigmoid(head(q[:, None].expand(5, 4, 8), torch.from_numpy(candidates)))
    np.testing.assert_allclose(probs, expected.detach().numpy(), rtol=1e-6)
    with pytest.raises(RetrievalError, match=r"\(Q, K, D\)"):
        head.score_candidates(q.numpy(), candidates[0])


def test_save_and_load_round_trip(tmp_path):
    torch.manual_seed(1)
    head = RerankHead(descriptor_dim=16, inputs=("q", "d", "q-d"))
    head.training_query_keys = np.array([5, -3, 11], dtype=np.int64)
    head.training_info = {"losses": [0.7, 0.3], "class_balance": {"positives": 10}}
    path = save_head(tmp_path / "heads" / "rerank.pt", head)
    loaded = load_head(path)
    assert loaded.inputs == ("q", "d", "q-d") and loaded.descriptor_dim == 16
    assert not loaded.training
    np.testing.assert_array_equal(loaded.training_query_keys, [5, -3, 11])
    assert loaded.training_info == head.training_info
    q, d = torch.randn(7, 16), torch.randn(7, 16)
    torch.testing.assert_close(loaded(q, d), head(q, d))
    payload = torch.load(path, weights_only=True)  # plain data only
    assert payload["format"] == HEAD_FORMAT and payload["format_version"] == 1
    names = sorted(p.name for p in path.parent.iterdir())
    assert names == ["rerank.pt", "rerank.pt.sha256"]  # no temp files left


def test_bad_head_files(tmp_path):
    with pytest.raises(HeadFileError, match="not found"):
        load_head(tmp_path / "missing.pt")
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a torch file")
    with pytest.raises(HeadFileError, match="not a readable"):
        load_head(broken)
    path = save_head(tmp_path / "head.pt", RerankHead(descriptor_dim=4))
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "format_version": 99}, tmp_path / "future.pt")
    with pytest.raises(HeadFileError, match="version 99"):
        load_head(tmp_path / "future.pt")
    torch.save({**payload, "config": '{"descriptor_dim": 5, "inputs": ["q", "d"]}'}, broken)
    with pytest.raises(HeadFileError, match="do not fit"):
        load_head(broken)
    torch.save({"format": "vinelpr-model"}, broken)
    with pytest.raises(HeadFileError, match="not a vinelpr re-ranking head"):
        load_head(broken)
