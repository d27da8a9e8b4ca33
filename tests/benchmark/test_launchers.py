"""Launcher settings: one local worker per visible GPU, sbatch pass-through options."""

from __future__ import annotations

import pytest
import torch

from nvsmask3d.benchmark.launchers import _extra_parameters, local_workers
from nvsmask3d.console import UserInputError


def test_one_worker_per_visible_gpu(monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    assert local_workers(None, None) == [None]
    assert local_workers(3, "cpu") == [None, None, None]
    with pytest.raises(UserInputError, match="no GPU is visible"):
        local_workers(None, "cuda")
    with pytest.raises(UserInputError, match="--workers must be >= 1"):
        local_workers(0, None)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    assert local_workers(None, None) == ["0", "1"]
    assert local_workers(3, "cuda") == ["0", "1", "0"]
    assert local_workers(None, "cpu") == [None]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "5,GPU-1234")  # the GPUs this process was given, by index or UUID
    assert local_workers(None, None) == ["5", "GPU-1234"]


def test_slurm_extra_options() -> None:
    assert _extra_parameters(["account=mylab", "--qos=high", "exclusive", "mail-type=END"]) == {
        "account": "mylab", "qos": "high", "exclusive": True, "mail_type": "END"}
    with pytest.raises(UserInputError, match="expected KEY=VALUE"):
        _extra_parameters(["=x"])
