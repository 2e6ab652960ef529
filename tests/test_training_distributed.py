"""Data-parallel gradients: two CPU processes under torchrun (gloo) give the gradients of
one process on the union batch."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from vinelpr.losses import Matryoshka, TruncatedSmoothAP
from vinelpr.training import compute_gradients

WORKER = textwrap.dedent(
    """
    import sys
    from pathlib import Path

    import numpy as np
    import torch
    from torch.nn.parallel import DistributedDataParallel

    sys.path.insert(0, sys.argv[2])
    import test_training_distributed as case
    from vinelpr.training import compute_gradients, rank_share
    from vinelpr.training.distributed import init_distributed, shutdown_distributed

    torch.set_num_threads(1)
    context = init_distributed("cpu")
    out = Path(sys.argv[1])
    x, pos, neg = case.toy_batch()
    share = rank_share(np.arange(len(x)), context.rank, context.world_size)
    sizes = [s.stop - s.start for s in
             (rank_share(np.arange(len(x)), r, context.world_size)
              for r in range(context.world_size))]
    for multistage in (True, False):
        model = DistributedDataParallel(case.toy_model())
        local = x[share]
        chunks = [{"x": local[:2]}, {"x": local[2:]}] if multistage else [{"x": local}]
        result = compute_gradients(model, chunks, case.loss(), pos, neg,
                                   multistage=multistage, context=context, share_sizes=sizes)
        grads = [p.grad for p in model.module.parameters()]
        torch.save({"grads": grads, "loss": result.loss},
                   out / f"toy-{int(multistage)}-{context.rank}.pt")
    model = DistributedDataParallel(case.sparse_model())
    items, spos, sneg = case.sparse_batch()
    share = rank_share(np.arange(len(items)), context.rank, context.world_size)
    sizes = [len(items) // 2, len(items) - len(items) // 2]
    from vinelpr.models import collate_inputs
    compute_gradients(model, [collate_inputs(items[share])], case.loss(), spos, sneg,
                      multistage=True, context=context, share_sizes=sizes)
    torch.save({"grads": [p.grad for p in model.module.parameters()]},
               out / f"sparse-{context.rank}.pt")
    shutdown_distributed(context)
    """
)


class Toy(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(5, 16), nn.Tanh(), nn.Linear(16, 8))

    def forward(self, batch: dict) -> dict:
        return {"global": self.net(batch["x"])}


def toy_model() -> nn.Module:
    torch.manual_seed(0)
    return Toy().double()


def loss() -> nn.Module:
    return Matryoshka(TruncatedSmoothAP(tau=0.1), dims=(4, 8), weights=(1.0, 0.5))


def _masks(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    place = torch.arange(n) % (n // 2)  # pairs split across the two ranks' shares
    distance = (place[:, None] - place[None, :]).abs()
    return (distance == 0) & ~torch.eye(n, dtype=torch.bool), distance >= 2


def toy_batch() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    x = torch.from_numpy(np.random.default_rng(1).normal(size=(11, 5)))
    return (x, *_masks(11))


def sparse_model() -> nn.Module:
    from vinelpr.models import build_model

    torch.manual_seed(0)
    return build_model(
        "minkunext_vine",
        stem_channels=4,
        encoder_channels=[4, 8, 8, 8],
        decoder_channels=8,
        descriptor_dim=8,
        conv0_kernel_size=3,
    ).train()


def sparse_batch() -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
    from vinelpr.preprocess.backbone import ModelInput

    rng = np.random.default_rng(2)
    items = np.empty(8, dtype=object)
    for i in range(8):
        cloud = rng.normal(size=(40, 3)) * [6, 6, 1] + (i % 4) * 3.0
        coords = np.unique(np.floor(cloud).astype(np.int32), axis=0)
        items[i] = ModelInput("sparse", coords=coords, feats=np.ones((len(coords), 1), "f4"))
    return (items, *_masks(8))


def _run_torchrun(tmp_path: Path) -> None:
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        str(script),
        str(tmp_path),
        str(Path(__file__).resolve().parent),
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]


def test_two_processes_give_the_gradients_of_one_on_the_union_batch(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    _run_torchrun(tmp_path)

    x, pos, neg = toy_batch()
    model = toy_model()
    reference = compute_gradients(model, [{"x": x}], loss(), pos, neg, multistage=False)
    expected = [p.grad for p in model.parameters()]
    for multistage in (1, 0):
        for rank in (0, 1):
            got = torch.load(tmp_path / f"toy-{multistage}-{rank}.pt", weights_only=True)
            assert got["loss"] == pytest.approx(reference.loss, rel=1e-12)
            for a, b in zip(got["grads"], expected, strict=True):
                assert torch.allclose(a, b, rtol=1e-10, atol=1e-12), (multistage, rank)

    # Sparse backbone with batch norm: each rank normalises its own share, exactly as one
    # process does with one chunk per share.
    items, spos, sneg = sparse_batch()
    from vinelpr.models import collate_inputs

    model = sparse_model()
    chunks = [collate_inputs(list(items[:4])), collate_inputs(list(items[4:]))]
    compute_gradients(model, chunks, loss(), spos, sneg, multistage=True)
    expected = [p.grad for p in model.parameters()]
    for rank in (0, 1):
        got = torch.load(tmp_path / f"sparse-{rank}.pt", weights_only=True)["grads"]
        for a, b in zip(got, expected, strict=True):
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("fails", [False, True])
def test_a_finished_rank_waits_for_its_peers_before_leaving_and_a_failed_one_does_not(
    monkeypatch, fails: bool
) -> None:
    """run_training leaves the process group through a barrier only when it finished:
    a rank that tears the group down while a peer's last collective is in flight can
    abort at exit, and a rank leaving on an error must not wait for peers."""
    from vinelpr.training import distributed, runner

    calls: list[str] = []
    context = distributed.DistContext(rank=0, world_size=2, owns_group=True)
    monkeypatch.setattr(runner, "init_distributed", lambda device: context)
    monkeypatch.setattr(distributed.dist, "is_initialized", lambda: True)
    monkeypatch.setattr(distributed.dist, "barrier", lambda: calls.append("barrier"))
    monkeypatch.setattr(distributed.dist, "destroy_process_group", lambda: calls.append("destroy"))

    def fake_run(*args, **kwargs):
        if fails:
            raise RuntimeError("training failed")
        return Path("run")

    monkeypatch.setattr(runner, "_run", fake_run)
    config = type("Config", (), {"train": type("Train", (), {"device": "cpu"})()})()
    if fails:
        with pytest.raises(RuntimeError, match="training failed"):
            runner.run_training(config)
        assert calls == ["destroy"]
    else:
        assert runner.run_training(config) == Path("run")
        assert calls == ["barrier", "destroy"]
