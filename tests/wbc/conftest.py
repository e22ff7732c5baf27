"""Fixtures shared by the wbc evaluation / deployment tests."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """The deployment setting; two OpenMP threads spin-wait on a loaded 2-core machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def tiny_checkpoint():
    """Write a checkpoint of an untrained tiny-preset model into a run folder (what load_policy reads)."""
    def write(run_dir):
        from wbc.config import preset
        from wbc.model import BehaviorWorldModel
        torch.manual_seed(0)
        cfg = preset("tiny")
        run_dir.mkdir(parents=True, exist_ok=True)
        torch.save({"config": cfg.to_dict(), "model": BehaviorWorldModel(cfg.model).state_dict()},
                   run_dir / "checkpoint.pt")
        return run_dir
    return write
