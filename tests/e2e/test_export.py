"""``python -m sacpipe.export RUN``: the exported policy acts as the checkpoint's actor does, loaded
without sacpipe as README.md shows."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sacpipe.checkpoint import find_checkpoint, load_components
from sacpipe.envs import make_env
from sacpipe.export import export_policy
from sacpipe.losses import make_policy
from sacpipe.resume import saved_config

from ..conftest import TINY, run_module, train_inprocess


def checkpoint_actions(run_dir: Path, observations: torch.Tensor) -> torch.Tensor:
    """The deterministic actions of the run's checkpointed actor, as evaluation takes them."""
    checkpoint = find_checkpoint(run_dir)
    cfg = saved_config(checkpoint)
    env = make_env(cfg.env, seed=0, device="cpu")
    actor = make_policy(cfg.loss, cfg.network, env.observation_spec, env.action_spec)
    load_components(checkpoint, {"actor": actor}, map_location="cpu")
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(TensorDict({"observation": observations}, batch_size=[len(observations)]))["action"]


README = Path(__file__).resolve().parents[2] / "README.md"


def readme_load(export_dir: Path):
    """The README's own loading code (its Python block after "loads without sacpipe"), run on
    ``export_dir``: ``(spec, act, policy)`` as the snippet defines them."""
    text = README.read_text()
    start = text.index("```python\n", text.index("loads without sacpipe")) + len("```python\n")
    snippet = text[start : text.index("```", start)]
    assert '"RUN/export/' in snippet  # the folder the test puts its own export in
    names: dict = {}
    exec(snippet.replace('"RUN/export/', f'"{export_dir}/'), names)
    return names["spec"], names["act"], names["policy"]


@pytest.mark.parametrize("loss", ["twin_q", "crossq"])
def test_exported_policy_acts_as_the_checkpoint(tmp_path, loss):
    # InvertedPendulum's actions lie in [-3, 3]: the bounds' mapping is part of what is checked
    run_dir = tmp_path / "run"
    train_inprocess(run_dir, ["env=inverted_pendulum", f"loss={loss}", *TINY])
    out, spec = export_policy(run_dir)
    assert out == run_dir / "export" and spec["action_high"] == [3.0] and spec["loss"] == loss
    observations = torch.randn(64, spec["observation_dim"]) * 2
    expected = checkpoint_actions(run_dir, observations)
    assert expected.abs().max() > 0  # a policy that acts, not zeros everywhere
    program = torch.export.load(out / "policy.pt2").module()
    _, act, readme_program = readme_load(out)
    with torch.no_grad():
        torch.testing.assert_close(program(observations), expected, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(act(observations), expected, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(readme_program(observations), expected, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(program(observations[:1]), expected[:1], rtol=1e-5, atol=1e-6)  # any batch size
    if loss == "crossq":  # the running statistics moved in training: the norms are not identities
        norm = next(layer for layer in spec["layers"] if layer["type"] == "BatchNorm1d")
        assert norm["args"]["eps"] == 1e-3
        state = torch.load(out / "policy_state_dict.pt", weights_only=True)
        assert not torch.allclose(state["0.running_mean"], torch.zeros_like(state["0.running_mean"]))


def test_export_cli_names_what_it_wrote_and_refuses_a_folder_without_a_run(tmp_path):
    run_dir = tmp_path / "run"
    train_inprocess(run_dir, ["env=inverted_pendulum", *TINY])
    proc = run_module("sacpipe.export", [str(run_dir), f"out={tmp_path / 'policy'}"])  # as evaluate takes it
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "policy").iterdir()) == [
        "policy.json",
        "policy.pt2",
        "policy_state_dict.pt",
    ]
    assert "env step 240" in proc.stdout
    proc = run_module("sacpipe.export", [str(tmp_path / "nothing")])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
