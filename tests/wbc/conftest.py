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
    """Write a checkpoint of an untrained tiny-preset model (`model_type` "bwm" or "mlp") into a
    run folder (what load_model / load_policy read)."""
    def write(run_dir, model_type="bwm"):
        from dataclasses import replace

        from wbc.config import preset
        from wbc.mlp_policy import build_model
        torch.manual_seed(0)
        cfg = replace(preset("tiny"), model_type=model_type)
        run_dir.mkdir(parents=True, exist_ok=True)
        torch.save({"config": cfg.to_dict(), "model": build_model(model_type, cfg.model).state_dict()},
                   run_dir / "checkpoint.pt")
        return run_dir
    return write
