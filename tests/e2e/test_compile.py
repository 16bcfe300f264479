"""``compile=true``: the whole update under ``torch.compile`` does the eager update's maths."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sacpipe.data import transitions
from sacpipe.trainer import Trainer
from sacpipe.validation import validate

from ..conftest import TINY, compose_config

UPDATES = 8


def run_updates(overrides: list[str], run_dir: Path) -> tuple[list[dict], dict, dict]:
    """The losses of ``UPDATES`` updates on fixed batches, and the loss module's tensors before and after them."""
    cfg = compose_config(["env=inverted_pendulum", *TINY, "logger=none", *overrides])
    validate(cfg)
    trainer = Trainer(cfg, run_dir)
    try:
        env = trainer.collection.env_factory(seed=0)
        trainer.buffer.extend(transitions(env.rollout(200, break_when_any_done=False)))
        env.close()
        torch.manual_seed(1)
        batches = [trainer.buffer.sample() for _ in range(UPDATES)]
        before = {k: v.clone() for k, v in trainer.loss.state_dict().items()}
        torch.manual_seed(2)  # the policy's ε
        losses = [{k: v.item() for k, v in trainer.update(batch).items()} for batch in batches]
        return losses, before, {k: v.clone() for k, v in trainer.loss.state_dict().items()}
    finally:
        trainer.close()


@pytest.mark.parametrize("loss", ["twin_q", "value_sac"])
def test_compiled_update_matches_the_eager_one(loss, tmp_path: Path):
    eager_losses, initial, eager_state = run_updates([f"loss={loss}"], tmp_path / "eager")
    # Inductor draws its own random numbers unless told to call torch's: with torch's, the same ε.
    with torch._inductor.config.patch(fallback_random=True):
        compiled_losses, compiled_initial, compiled_state = run_updates(
            [f"loss={loss}", "compile=true"], tmp_path / "compiled"
        )
    for step, (a, b) in enumerate(zip(eager_losses, compiled_losses, strict=True)):
        assert a.keys() == b.keys()
        for key in a:
            assert b[key] == pytest.approx(a[key], rel=1e-4, abs=1e-5), f"{key} at update {step}"
    assert eager_state.keys() == compiled_state.keys()
    for name, tensor in eager_state.items():  # networks, targets (the target update ran), α
        torch.testing.assert_close(compiled_state[name], tensor, rtol=1e-4, atol=1e-5, msg=name)
    targets = [n for n in eager_state if n.startswith("target_") and "network_params" in n]  # θ̄ (ψ̄)
    assert targets and all(not torch.equal(eager_state[n], initial[n]) for n in targets)  # they moved
    assert all(torch.equal(compiled_initial[n], t) for n, t in initial.items())  # from the same start
