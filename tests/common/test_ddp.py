"""Data-parallel training (common.training.Run): 2 gloo processes on a tiny grounder give the gradient
of one process on the same global batch."""
import socket

import numpy as np
import pytest
import torch

TINY = {"size": 16, "cameras": ["front"], "dim": 32, "layers": 1, "heads": 2, "patch": 8}


def batch(B=4, N=3, S=16):
    """A global batch of `grounding.train.trainer.loss_fn`'s shape, the same in every process."""
    from grounding.atoms import atom_rows
    from sim.predicates import all_ground_atoms
    g = torch.Generator().manual_seed(0)
    objects = {"block1": "block", "block2": "block", "bowl1": "bowl"}
    rows = atom_rows(all_ground_atoms(objects), list(objects), True)
    scene = {"rgb": torch.rand(B, 1, 3, S, S, generator=g), "depth": torch.rand(B, 1, 1, S, S, generator=g) + 0.5,
             "xyz": torch.rand(B, 1, 3, S, S, generator=g), "robot": torch.rand(B, 8, generator=g),
             "ee": torch.rand(B, 3, generator=g), "references": torch.rand(B, N, 3, 32, 32, generator=g),
             "count": torch.tensor([N, N - 1, N, N - 2])}
    rows = torch.stack([rows] * B)
    rows[1, -7:] = -1                                         # unequal atom counts: normalisers differ per shard
    labels = (torch.rand(rows.shape[:2], generator=g) < 0.3).float()
    positions = torch.rand(B, N, 3, generator=g)
    masks = torch.randint(0, N + 1, (B, 1, S, S), generator=g).to(torch.uint8)
    return scene, rows, labels, positions, masks


def gradient(model, data, run=None) -> torch.Tensor:
    from grounding.train.trainer import TrainConfig, loss_fn
    cfg = TrainConfig(mask_weight=0.5)
    weights = torch.rand(13, 2, generator=torch.Generator().manual_seed(1)) + 0.5
    if run is None:
        loss, _ = loss_fn(model, data, weights, cfg, "cpu")
    else:
        scene, rows, labels, positions, masks = data
        index = run.shard(np.arange(len(rows)))
        shard = ({k: v[index] for k, v in scene.items()}, rows[index], labels[index], positions[index], masks[index])
        net = run.wrap(model)                 # kept until backward: its hooks average the gradients
        loss, _ = loss_fn(net, shard, weights, cfg, "cpu", run.mean)
    model.zero_grad()
    loss.backward()
    return torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])


def tiny_model():
    from grounding.models import build_model
    torch.manual_seed(0)
    return build_model("ootamp", TINY)


def rank_gradient(rank: int, port: int, out: str):
    import os
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE="2", RANK=str(rank), LOCAL_RANK=str(rank))
    from common.training import Run
    torch.set_num_threads(1)
    run = Run(out, minutes=1.0, max_steps=1)
    g = gradient(tiny_model(), batch(), run)
    if run.main:
        torch.save(g, f"{out}/ddp.pt")
    run.close()


def test_two_gloo_processes_give_one_process_gradient_on_the_same_global_batch(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    torch.multiprocessing.spawn(rank_gradient, args=(port, str(tmp_path)), nprocs=2, join=True)
    ddp = torch.load(tmp_path / "ddp.pt", weights_only=True)
    one = gradient(tiny_model(), batch())
    assert ddp.shape == one.shape and float(one.abs().max()) > 0
    assert torch.allclose(ddp, one, rtol=1e-4, atol=1e-6), float((ddp - one).abs().max())


def test_data_parallel_needs_a_step_budget(tmp_path, monkeypatch):
    from common.training import Run
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(ValueError, match="--steps"):
        Run(tmp_path, minutes=1.0)
