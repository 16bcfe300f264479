"""A new loss is its package and its YAML, nothing else: a throwaway third loss, written to a folder
of its own that joins the ``sacpipe.losses`` package and Hydra's search path, is composed,
type-checked, validated (its own key included), built and trained like the shipped ones."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

import sacpipe.losses
from sacpipe.config import ConfigError
from sacpipe.losses.registry import losses
from sacpipe.schemas import register_configs
from sacpipe.validation import validate

from ..conftest import SHORT_EPISODES, TINY, compose_config, read_scalar

MODULE = '''
"""Twin-Q SAC with its critic loss scaled: a throwaway loss for the registry test."""

from dataclasses import dataclass

from sacpipe.config import TargetLossConfig
from sacpipe.losses.base import loss_kwargs
from sacpipe.losses.registry import LossEntry
from sacpipe.losses.twin_q import TwinQSACLoss
from sacpipe.networks import make_qvalue


@dataclass
class ScaledCriticConfig(TargetLossConfig):  # a loss with target critics: loss.tau
    name: str = "scaled_critic"
    num_qvalue_nets: int = 3
    critic_scale: float = 1.0


class ScaledCriticLoss(TwinQSACLoss):
    def __init__(self, actor, qvalue, *, critic_scale, **kwargs):
        super().__init__(actor, qvalue, **kwargs)
        self.critic_scale = critic_scale

    def qvalue_loss(self, s, a, y):
        loss, q = super().qvalue_loss(s, a, y)
        return self.critic_scale * loss, q


def make_scaled_critic_loss(cfg, alpha, network, observation_spec, action_spec, actor):
    qvalue = make_qvalue(network, observation_spec, action_spec, cfg.num_qvalue_nets)
    return ScaledCriticLoss(actor, qvalue, critic_scale=cfg.critic_scale, **loss_kwargs(cfg, alpha, action_spec))


LOSSES = (LossEntry("scaled_critic", ScaledCriticConfig, make_scaled_critic_loss),)
'''

YAML = """
defaults:
  - /schema_loss_scaled_critic@_here_
  - _self_
critic_scale: 0.25
"""


@pytest.fixture
def third_loss(tmp_path: Path, monkeypatch):
    """The throwaway loss's package and YAML, registered as a user's would be: the package in
    ``sacpipe.losses``, the YAML in a ``loss`` group on Hydra's search path."""
    package = tmp_path / "losses"
    (package / "scaled_critic").mkdir(parents=True)
    (package / "scaled_critic" / "__init__.py").write_text(textwrap.dedent(MODULE))
    conf = tmp_path / "conf" / "loss"
    conf.mkdir(parents=True)
    (conf / "scaled_critic.yaml").write_text(YAML)
    monkeypatch.setattr(sacpipe.losses, "__path__", [*sacpipe.losses.__path__, str(package)])
    losses.cache_clear()
    register_configs()
    yield [f"hydra.searchpath=[file://{tmp_path / 'conf'}]", "loss=scaled_critic"]
    losses.cache_clear()


def test_a_third_loss_needs_only_its_package_and_yaml(third_loss, tmp_path: Path):
    from sacpipe.trainer import train

    assert set(losses()) == {"crossq", "twin_q", "twin_q_torchrl", "value_sac", "scaled_critic"}
    cfg = compose_config(["env=inverted_pendulum", *third_loss, *TINY])
    validate(cfg)
    assert (cfg.loss.critic_scale, cfg.loss.num_qvalue_nets) == (0.25, 3)
    run_dir = tmp_path / "run"
    summary = train(cfg, run_dir)
    assert summary["status"] == "completed" and summary["updates"] > 0
    assert read_scalar(run_dir, "train/loss_qvalue")
    # Its optimizer groups and session reset are the loss's own (inherited here): three critics trained.
    from sacpipe.checkpoint import checkpoints_in, read_tensors

    stacked = [
        t.shape for t in read_tensors(checkpoints_in(run_dir / "checkpoints")[-1])["loss"].values() if t.dim() == 3
    ]
    assert stacked and all(
        shape[0] == 3 for shape in stacked
    )  # [members, in, out] weights and [members, 1, out] biases


def test_a_third_loss_keys_are_typed_and_checked(third_loss):
    with pytest.raises(Exception, match="critic_scale"):  # OmegaConf's type check, at composition
        compose_config([*third_loss, "loss.critic_scale=abc"])
    cfg = compose_config([*third_loss, "+loss.critic_scal=1"])
    with pytest.raises(ConfigError, match=r"loss.critic_scal.*did you mean loss.critic_scale"):
        validate(cfg)
    other = compose_config([arg for arg in third_loss if arg.startswith("hydra.")] + ["+loss.critic_scale=1"])
    with pytest.raises(ConfigError, match=r"a key of loss=scaled_critic, not of the chosen loss=twin_q"):
        validate(other)


def test_diagnostics_follow_the_registry():
    cfg = compose_config(["loss=twin_q_torchrl", "loss.diagnostics=true"])
    with pytest.raises(ConfigError, match=r"loss\.diagnostics=True is not allowed"):
        validate(cfg)
    assert losses()["twin_q"].diagnostics and not losses()["twin_q_torchrl"].diagnostics


def test_memory_check_counts_each_loss_networks():
    from sacpipe.device import network_bytes
    from sacpipe.envs import make_env

    env = make_env(compose_config(["env=halfcheetah"]).env)
    spec = env.observation_spec, env.action_spec
    sizes = {name: network_bytes(compose_config([f"loss={name}", *SHORT_EPISODES]), *spec) for name in losses()}
    env.close()
    assert sizes["value_sac"] > sizes["twin_q"]  # V and its target on top of the twin critics
    assert sizes["twin_q_torchrl"] == pytest.approx(sizes["twin_q"], rel=1e-3)  # the same networks
    assert sizes["crossq"] < sizes["twin_q"]  # critics of the same width, but no target copies
    assert torch.zeros(1).device.type == "cpu"  # the meta-device count left the default device as it was


def test_registering_the_configs_imports_no_torchrl():
    # Every command registers the schemas (--help and refused commands too): the loss packages'
    # __init__ hold only configs, their losses are imported when one is built.
    code = (
        "import sys; from sacpipe.schemas import register_configs; register_configs(); "
        "from sacpipe.losses import losses; assert len(losses()) == 4; "
        "heavy = sorted(m for m in ('torch', 'torchrl', 'tensordict') if m in sys.modules); print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]"
