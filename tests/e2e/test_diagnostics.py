"""loss.diagnostics=true: the collapse diagnostics reach the run's metrics, for both sacpipe losses."""

from __future__ import annotations

import math

import pytest

from tests.conftest import SHORT_EPISODES, TINY, read_scalar, train_inprocess

COMMON = {"td_error", "qvalue_target", "policy_log_std", "grad_norm_actor", "grad_norm_critic", "grad_norm_alpha"}
PER_LOSS = {
    "twin_q": COMMON,
    "value_sac": COMMON | {"value_target", "value_error", "target_state_value", "grad_norm_value"},
}


@pytest.mark.parametrize("loss", list(PER_LOSS))
def test_diagnostics_are_logged_and_change_no_number(tmp_path, loss):
    overrides = ["env=halfcheetah", f"loss={loss}", *TINY, *SHORT_EPISODES]
    train_inprocess(tmp_path / "plain", overrides)
    train_inprocess(tmp_path / "diag", [*overrides, "loss.diagnostics=true"])
    written = {p.stem for p in (tmp_path / "diag" / "metrics" / "scalars" / "train").glob("*.csv")}
    plain = {p.stem for p in (tmp_path / "plain" / "metrics" / "scalars" / "train").glob("*.csv")}
    assert written - plain == PER_LOSS[loss]
    for name in PER_LOSS[loss]:
        rows = read_scalar(tmp_path / "diag", f"train/{name}")
        assert rows and all(math.isfinite(value) for _, value in rows), name
        if name.startswith(("grad_norm", "td_error")):
            assert all(value > 0 for _, value in rows), name
    for name in plain:  # the diagnostics draw no random numbers and touch no parameter
        assert read_scalar(tmp_path / "diag", f"train/{name}") == read_scalar(tmp_path / "plain", f"train/{name}")
    assert read_scalar(tmp_path / "diag", "eval/return_mean") == read_scalar(tmp_path / "plain", "eval/return_mean")
