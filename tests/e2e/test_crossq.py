"""loss=crossq end to end: it trains with either collector, checkpoints its renorm statistics and
their counts, reports its diagnostics, and evaluates (and films) with the running statistics."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sacpipe.checkpoint import checkpoints_in, load_components
from sacpipe.envs import make_env
from sacpipe.losses import make_loss, make_policy
from sacpipe.losses.crossq.networks import BatchRenorm
from sacpipe.resume import saved_config

from ..conftest import SHORT_EPISODES, TINY, read_scalar, run_module, train_inprocess

CROSSQ = ["env=halfcheetah", *SHORT_EPISODES, "loss=crossq", "loss.critic_hidden_sizes=[32,32]"]


def loaded(checkpoint: Path):
    """The actor and loss of a checkpoint, built from its config and loaded as a resume loads them."""
    cfg = saved_config(checkpoint)
    env = make_env(cfg.env, seed=0)
    actor = make_policy(cfg.loss, cfg.network, env.observation_spec, env.action_spec)
    loss = make_loss(cfg.loss, cfg.alpha, cfg.network, env.observation_spec, env.action_spec, actor)
    env.close()
    load_components(checkpoint, {"loss": loss, "actor": actor}, map_location=torch.device("cpu"))
    return actor, loss


def counts(module: torch.nn.Module) -> set[int]:
    return {int(m.num_batches_tracked) for m in module.modules() if isinstance(m, BatchRenorm)}


@pytest.mark.parametrize("overrides", [["loss.diagnostics=true"], ["collector.kind=torchrl"]], ids=["lean", "torchrl"])
def test_crossq_trains_and_checkpoints_its_statistics(overrides, tmp_path: Path):
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, [*CROSSQ, *TINY, *overrides])
    assert summary["status"] == "completed" and summary["updates"] > 0 and summary["episodes"] >= 2
    _, loss = loaded(checkpoints_in(run_dir / "checkpoints")[-1])
    updates = summary["updates"]
    assert counts(loss.qvalue_network) == {updates}  # one joint train-mode pass per update
    assert counts(loss.actor_network) == {updates // 3}  # the actor's own pass, every 3rd update
    assert not [k for k in loss.state_dict() if k.startswith("target_") and k != "target_entropy"]
    actor_rows, critic_rows = read_scalar(run_dir, "train/loss_actor"), read_scalar(run_dir, "train/loss_qvalue")
    assert actor_rows and [s for s, _ in actor_rows] == [s for s, _ in critic_rows]
    if "loss.diagnostics=true" in overrides:
        for name in ("qvalue_target", "td_error", "policy_log_std", "grad_norm_critic", "grad_norm_actor"):
            assert read_scalar(run_dir, f"train/{name}"), name


def test_evaluate_acts_with_the_checkpoints_running_statistics(tmp_path: Path):
    run_dir = tmp_path / "run"
    train_inprocess(run_dir, [*CROSSQ, *TINY])
    checkpoint = checkpoints_in(run_dir / "checkpoints")[-1]
    cfg = saved_config(checkpoint)
    env = make_env(cfg.env, seed=0)
    actor = make_policy(cfg.loss, cfg.network, env.observation_spec, env.action_spec)  # as evaluate builds it
    fresh = [m.running_mean.clone() for m in actor.modules() if isinstance(m, BatchRenorm)]
    load_components(checkpoint, {"actor": actor}, map_location=torch.device("cpu"))
    _, loss = loaded(checkpoint)  # the statistics training left, through the loss's own state
    trained = [m.running_mean for m in loss.actor_network.modules() if isinstance(m, BatchRenorm)]
    means = [m.running_mean for m in actor.modules() if isinstance(m, BatchRenorm)]
    assert all(torch.equal(m, t) for m, t in zip(means, trained, strict=True))
    assert not all(torch.equal(m, f) for m, f in zip(means, fresh, strict=True))
    assert not actor.training  # deterministic actions from the running statistics
    env.close()

    video = tmp_path / "episode.gif"
    args = [f"checkpoint={run_dir}", "episodes=1", "video=true", "video_format=gif", f"video_path={video}"]
    proc = run_module("sacpipe.evaluate", [*args, "video_width=64", "video_height=48", "video_steps=3"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "return" in proc.stdout and video.read_bytes()[:3] == b"GIF"
