"""What a run records besides its checkpoints: the losses averaged over each logging window, the
run's counters and timers (:class:`RunState`), its ``summary.json`` and the lines it prints."""

from __future__ import annotations

import math
from collections.abc import Iterator, MutableMapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from tensordict import TensorDict, TensorDictBase
from torch import Tensor


def clock(seconds: float) -> str:
    """``h:mm:ss``."""
    minutes, secs = divmod(round(seconds), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}"


def crosses(start: int, end: int, every: int) -> bool:
    """Whether a multiple of ``every`` lies in ``(start, end]``: a batch ending at ``end`` passed
    an evaluation or loss record that falls due every ``every`` steps (the same after a resume)."""
    return end // every > start // every


def new_batch(start: int, frames_per_batch: int, total_steps: int) -> dict:
    """A batch's record in the run state (``RunState.batch``), kept while it is collected, trained
    on and recorded, so that a stop inside it leaves what a resume needs to finish it."""
    return {
        "start": start,
        "target": min(frames_per_batch, total_steps - start),
        "frames": 0,
        "episodes": [],
        "updates_left": None,  # known once the batch is collected
        "recorded": False,
    }


@dataclass
class RunState(MutableMapping):
    """The run's counters, eval results and timers, checkpointed as JSON so that a resumed run goes
    on where the stopped one was. A mapping of its fields too: TorchRL's JSON checkpoint adapter
    saves a mapping and restores it in place (``clear`` then ``update``)."""

    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    prefill_steps: int = 0
    prefill_episodes: int = 0
    final_eval_return: float | None = None
    best_eval_return: float | None = None
    timers: dict[str, float] = field(default_factory=lambda: {"train": 0.0, "eval": 0.0, "prefill": 0.0, "wall": 0.0})
    resumes: int = 0
    wandb_id: str | None = None
    run_id: str | None = None  # the run's identity (RUN/run.json); None in a checkpoint of an older sacpipe
    target_reached_at: int | None = None  # env step of the first eval reaching eval.target_return
    prefill_rng: dict | None = None  # the prefill env's RNG while a stop has left the prefill unfinished
    batch: dict | None = None  # the batch in progress when a stop came (see Trainer._train)

    def _names(self) -> list[str]:
        return [f.name for f in fields(self)]

    def __getitem__(self, key: str) -> Any:
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __setitem__(self, key: str, value: Any) -> None:
        if key not in self._names():
            raise KeyError(f"the run state has no {key!r}")
        setattr(self, key, value)

    def __delitem__(self, key: str) -> None:
        raise TypeError("the run state's fields cannot be removed")

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(fields(self))

    def clear(self) -> None:
        """Every field back to its default (a restore then sets the saved values)."""
        fresh = type(self)()
        for name in self._names():
            setattr(self, name, getattr(fresh, name))

    def record_eval(self, mean: float) -> None:
        self.final_eval_return = mean
        self.best_eval_return = mean if self.best_eval_return is None else max(self.best_eval_return, mean)


class LossWindow:
    """The loss module's outputs summed over the updates since the last record, in place (no new
    TensorDict per update), and the last entropy (logged with each episode).

    An update whose outputs are another set of keys (a loss with a policy delay: the actor's losses
    every few updates) is summed apart, so that each key's mean is over the updates that gave it.
    """

    def __init__(self, device) -> None:
        self.device = device
        self.windows: dict[frozenset, list] = {}  # the keys of an update's outputs: [their sums, count]
        self.last_entropy = None

    def add(self, out: TensorDictBase) -> None:
        entropy = out.get("entropy", None)
        if entropy is not None:
            self.last_entropy = entropy
        keys = frozenset(out.keys())
        window = self.windows.get(keys)
        if window is None:
            self.windows[keys] = [out.clone(), 1]
        else:
            window[0].add_(out)
            window[1] += 1

    def flush(self) -> dict[str, float]:
        """``train/<key>``: each output's mean over the window's updates that gave it; the window then starts again."""
        sums: dict[str, Tensor] = {}
        counts: dict[str, int] = {}
        for total, count in self.windows.values():
            for key, value in total.items():
                sums[key] = value if key not in sums else sums[key] + value
                counts[key] = counts.get(key, 0) + count
        self.windows = {}
        return {f"train/{key}": (value / counts[key]).item() for key, value in sums.items()}

    def entropy(self) -> float:
        return math.nan if self.last_entropy is None else self.last_entropy.item()

    def state_dict(self) -> dict:
        windows = list(self.windows.values())
        first = windows[0] if windows else (None, 0)
        return {  # the first window as before, so that older sacpipe reads a one-window state as its own
            "sums": {} if first[0] is None else first[0].to_dict(),
            "count": first[1],
            "more": [{"sums": total.to_dict(), "count": count} for total, count in windows[1:]],
            "last_entropy": self.last_entropy,
        }

    def load_state_dict(self, state: dict) -> None:
        self.windows = {}
        for window in [{"sums": state["sums"], "count": state["count"]}, *state.get("more", [])]:
            if window["sums"]:
                total = TensorDict(window["sums"], batch_size=[], device=self.device)
                self.windows[frozenset(total.keys())] = [total, int(window["count"])]
        self.last_entropy = state["last_entropy"]


def summary(state: RunState, status: str, wall_time: float, **facts: Any) -> dict:
    """``summary.json``'s content: the status, the counters and eval results, the times and
    throughputs (training time only), and ``facts`` (run name, env id, sessions, device, ...)."""
    timers = state.timers
    train_time = max(timers["train"], 1e-9)
    trained_steps = state.env_steps - state.prefill_steps
    error = facts.pop("error", None)
    out = {
        "status": status,
        "run_name": facts.pop("run_name"),
        "env_id": facts.pop("env_id"),
        "eval_episode_steps": facts.pop("eval_episode_steps"),  # what an eval return sums over, at most
        "env_steps": state.env_steps,
        "prefill_steps": state.prefill_steps,
        "prefill_episodes": state.prefill_episodes,
        "episodes": state.episodes,
        "updates": state.updates,
        "session": facts.pop("session"),
        "sessions": facts.pop("sessions"),
        "final_eval_return": state.final_eval_return,
        "best_eval_return": state.best_eval_return,
        "wall_time_s": round(wall_time, 3),
        "train_time_s": round(timers["train"], 3),
        "eval_time_s": round(timers["eval"], 3),
        "prefill_time_s": round(timers["prefill"], 3),
        "env_steps_per_s": round(trained_steps / train_time, 2) if trained_steps else 0.0,
        "updates_per_s": round(state.updates / train_time, 2) if state.updates else 0.0,
        "device": facts.pop("device"),
        "seed": facts.pop("seed"),
        "resumes": state.resumes,
        "target_reached_at": state.target_reached_at,
        "last_checkpoint": facts.pop("last_checkpoint"),
        # where resume= goes on from: a second signal stops a run past its newest checkpoint
        "last_checkpoint_step": facts.pop("last_checkpoint_step"),
        **facts,
    }
    if error is not None:
        out["error"] = error
    return out


def eval_line(
    state: RunState, total_steps: int, mean: float, std: float, alpha: float, since: tuple[int, float] | None = None
) -> str:
    """``env step 12000/300000: eval return 5330.2 ± 20.1, α 0.213, 152 env steps/s, 0:31:36 left``:
    the throughput as the summary counts it (training time only), the time left at the rate of
    training and evaluation together. ``since``: ``(env steps, training seconds)`` as this process
    began; once it has trained past them, the time left trains at its own rate (a run resumed
    beside other work, or on another machine, trains at another speed than before), and evaluates
    at the whole run's evaluation seconds per env step (a window since a resume may hold one
    evaluation and few steps)."""
    timers = state.timers
    trained = state.env_steps - state.prefill_steps
    sps = f"{trained / timers['train']:.0f} env steps/s" if trained and timers["train"] > 0 else "no training yet"
    left = ""
    if trained and timers["train"] > 0:
        per_step = timers["train"] / trained
        if since is not None and state.env_steps > max(since[0], state.prefill_steps):
            per_step = (timers["train"] - since[1]) / (state.env_steps - max(since[0], state.prefill_steps))
        left = f", {clock((total_steps - state.env_steps) * (per_step + timers['eval'] / trained))} left"
    return f"env step {state.env_steps}/{total_steps}: eval return {mean:.1f} ± {std:.1f}, α {alpha:.3g}, {sps}{left}"


def closing_line(summary: dict, total_steps: int, run_dir: Path, target: float | None = None) -> str:
    """The run's last line: status (and the ``eval.target_return`` that ended it), final and best
    eval return (or that there was none yet), wall time, folder."""
    final, best = summary["final_eval_return"], summary["best_eval_return"]
    if final is None and best is None:
        returns = "no eval yet" if summary["status"] != "completed" else "no eval"
    elif final is None:  # stopped before its final eval
        returns = f"no final eval, best eval return {best:.1f}"
    else:
        returns = f"final eval return {final:.1f}, best {best:.1f}"
    reached = summary.get("target_reached_at")
    status = summary["status"]
    if reached is not None and target is not None and status == "completed":
        status = f"completed: eval.target_return={target:g} reached"
    wall = clock(summary["wall_time_s"])
    line = f"{status} at env step {summary['env_steps']}/{total_steps}: {returns}, wall {wall}, {run_dir}"
    kept = summary.get("last_checkpoint_step")
    if summary["status"] != "completed" and kept != summary["env_steps"]:
        line += (
            f" (a resume goes on from env step {kept}, its newest checkpoint)"
            if kept is not None
            else (" (no checkpoint to resume from)")
        )
    return line
