"""The GPU paths that can be checked without a GPU: what they hand to CUDA's tools, what they
refuse, and a checkpoint written on CUDA resumed on the CPU."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import is_tensor_collection
from torchrl.checkpoint import GlobalRNGState

from sacpipe.config import ConfigError
from sacpipe.loggers import csv_texts
from sacpipe.trainer import train
from sacpipe.validation import validate

from ..conftest import TINY, compose_config, read_scalar, train_inprocess
from .test_resume import resume_here


class CaptureContract:
    """tensordict's ``CudaGraphModule`` as it behaves when it records, run eagerly: it refuses a
    function whose output is not a TensorDict ("The output of the function must be a tensordict,
    a tensorclass or None") and returns clones of the recorded outputs."""

    calls = 0

    def __init__(self, module, *, in_keys, out_keys, warmup, device=None) -> None:
        assert in_keys == [] and out_keys == []  # a plain function of one TensorDict
        self.module = module

    def __call__(self, batch):
        out = self.module(batch)
        if not is_tensor_collection(out):
            raise RuntimeError(f"The output of the function must be a tensordict, got {type(out).__name__}")
        CaptureContract.calls += 1
        return out.clone()


def test_cudagraphs_update_is_recordable_and_does_the_eager_maths(tmp_path: Path, monkeypatch):
    monkeypatch.setattr("sacpipe.update.CudaGraphModule", CaptureContract)
    overrides = ["env=inverted_pendulum", *TINY, "device=cpu"]
    cfg = compose_config([*overrides, "cudagraphs=true"])  # not validated: cudagraphs=true needs CUDA
    summary = train(cfg, tmp_path / "graphed")
    eager = train_inprocess(tmp_path / "eager", overrides)
    assert summary["status"] == "completed" and CaptureContract.calls == summary["updates"] > 0
    # The losses come out of the recorded function's TensorDict, the objective apart from them.
    assert read_scalar(tmp_path / "graphed", "train/loss_qvalue")
    assert not (tmp_path / "graphed" / "metrics" / "scalars" / "train" / "_objective.csv").exists()
    assert summary["updates"] == eager["updates"]
    assert csv_texts(tmp_path / "graphed") == csv_texts(tmp_path / "eager")


@pytest.mark.parametrize(
    ("capability", "archs", "refused"),
    [
        ((12, 0), ["sm_80", "sm_90"], True),  # a newer GPU than the build's kernels, no PTX
        ((7, 0), ["sm_80", "sm_90"], True),  # an older one
        ((8, 6), ["sm_80", "sm_90"], False),  # sm_80 kernels run on sm_86
        ((12, 0), ["sm_80", "sm_90", "compute_90"], False),  # PTX compiles for it
        ((9, 0), ["sm_90a"], False),
    ],
)
def test_device_refuses_a_gpu_this_torch_build_cannot_run(monkeypatch, capability, archs, refused):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    monkeypatch.setattr(torch.cuda, "get_device_capability", lambda index=None: capability)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda index=None: "Some GPU")
    monkeypatch.setattr(torch.cuda, "get_arch_list", lambda: archs)
    for device in ("cuda", "auto"):
        cfg = compose_config(["env=inverted_pendulum", f"device={device}"])
        if refused:
            with pytest.raises(ConfigError, match=r"device=.* is not allowed: cpu, or a torch build with kernels for"):
                validate(cfg)
        else:
            validate(cfg)


def test_run_trained_on_cuda_resumes_on_the_cpu(tmp_path: Path, monkeypatch, capsys):
    # A checkpoint written on a GPU holds the CUDA generators' states (TorchRL's GlobalRNGState);
    # `resume=RUN device=cpu` on a machine without one must go on, without them, and say so.
    cuda_state = GlobalRNGState.state_dict
    with monkeypatch.context() as patch:
        patch.setattr(
            GlobalRNGState,
            "state_dict",
            lambda self: {**cuda_state(self), "torch_cuda": [torch.zeros(16, dtype=torch.uint8)]},
        )
        train_inprocess(tmp_path / "run", ["env=inverted_pendulum", *TINY])
    summary = resume_here(tmp_path / "run", ["total_steps=480", "device=cpu"])
    assert summary["status"] == "completed" and summary["env_steps"] == 480
    assert "the RNG state of 1 CUDA device(s), 0 visible here" in capsys.readouterr().err
