"""Data: the replay buffer, the random-policy prefill and the collector.

The buffer is TorchRL's ``TensorDictReplayBuffer`` on a ``LazyTensorStorage`` (uniform sampling
with replacement), written and sampled through :class:`ReplayBuffer`'s lean paths. Only the keys the losses
read are stored: the collector's batches also carry the policy's ``loc``/``scale`` and trajectory
ids, which would double the memory of a 1M buffer.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer, TensorDictRoundRobinWriter
from torchrl.data.replay_buffers.storages.utils import _get_default_collate
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType
from torchrl.modules import ProbabilisticActor

from sacpipe.collector import StepCollector
from sacpipe.config import BufferConfig, CollectorConfig, EnvConfig, PrefillConfig
from sacpipe.envs import make_env, step_counter, with_episode_limit
from sacpipe.networks import TanhSquash, policy_net

TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def transitions(data: TensorDictBase) -> TensorDictBase:
    """The part of a rollout that the replay buffer keeps."""
    return data.select(*TRANSITION_KEYS)


def ended_episodes(data: TensorDictBase) -> list[list]:
    """``[return, length]`` of each episode that ended in a rollout, in order (plain numbers: the
    episodes of a batch not yet recorded are kept in the run state, which is JSON)."""
    done = data["next", "done"].squeeze(-1)
    if not done.any():
        return []
    returns = data["next", "episode_reward"][done].squeeze(-1).tolist()
    lengths = data["next", "step_count"][done].squeeze(-1).tolist()
    return [[ret, length] for ret, length in zip(returns, lengths, strict=True)]


class StorageLayout(NamedTuple):
    """A storage's tensors by key, as :class:`ReplayBuffer` reads and writes them: ``top`` holds the
    top level's (``index`` among them), ``nested`` each nested TensorDict's, ``written`` the ones
    an ``extend`` copies rows into (all but ``index``, which it computes), ``counts`` the keys at
    each level when they were read."""

    rows: TensorDictBase
    counts: tuple[int, ...]
    top: list
    nested: list
    written: list
    index: torch.Tensor | None


class ReplayBuffer(TensorDictReplayBuffer):
    """TorchRL's ``TensorDictReplayBuffer`` whose ``sample()`` gathers the batch straight from its
    storage: the same rows, drawn by the same call as its ``RandomSampler`` (the storage's
    ``_rand_given_ndim``, so the same random numbers), the same keys (``index`` included), dtypes
    and devices, as copies.

    What it leaves out is what this buffer never uses: the sampler, sample-unit, generation,
    collate, pinning, prefetch and transform machinery, its locks (one thread writes and samples),
    the info dict and the sample counters. On HalfCheetah shapes a ``sample(256)`` takes 0.39× the
    time of TorchRL's back to back, 0.23 against 0.45 ms inside the training loop (docs/BENCHMARKS.md).
    It takes TorchRL's own path whenever the buffer is set up otherwise (checked on each call, so
    a sampler or transform set later is honoured), for ``return_info=True``, for a batch size other
    than the buffer's, and for an empty storage.
    """

    def __init__(self, *, storage: LazyTensorStorage, batch_size: int, **kwargs) -> None:
        super().__init__(storage=storage, batch_size=batch_size, **kwargs)
        if not self._plain():
            raise TypeError(
                "ReplayBuffer's lean sample needs a 1-D LazyTensorStorage, a RandomSampler, the default "
                "collate and no transform, sample unit, pinning, prefetch or generation tracking"
            )
        self._layout: StorageLayout | None = None

    def _plain(self) -> bool:
        """Whether TorchRL's ``sample()`` here is the uniform draw and the storage's rows, nothing more."""
        storage = self._storage
        return (
            type(self._sampler) is RandomSampler
            and type(storage) is LazyTensorStorage
            and storage.ndim == 1
            and (self._transform is None or not len(self._transform))
            and self._collate_fn is _get_default_collate(storage)
            and self._sample_unit is None
            and not self._pin_memory
            and not self._prefetch
            and not getattr(self._writer, "tracks_generations", False)
        )

    def sample(self, batch_size: int | None = None, return_info: bool = False, **kwargs) -> TensorDictBase:
        storage = self._storage
        lean = not return_info and not kwargs and batch_size in (None, self._batch_size)
        if not (lean and len(storage) and self._plain()):
            return super().sample(batch_size, return_info=return_info, **kwargs)
        layout = self._storage_layout()
        index = storage._rand_given_ndim(self._batch_size)
        shape, device = index.shape, layout.rows.device
        batch = {key: leaf[index] for key, leaf in layout.top}
        for key, leaves in layout.nested:
            batch[key] = TensorDict._new_unsafe({k: leaf[index] for k, leaf in leaves}, batch_size=shape, device=device)
        return TensorDict._new_unsafe(batch, batch_size=shape, device=device)

    def extend(self, tensordicts: TensorDictBase, **kwargs) -> torch.Tensor:
        """TorchRL's ``extend``, with the rows written into the storage's tensors key by key.

        The bookkeeping is TorchRL's own, in its order (``TensorDictRoundRobinWriter.extend``, then
        the sampler's ``extend`` and the buffer's notice of new rows): the indices ``cursor … cursor
        + n − 1`` modulo the capacity, the writer's cursor and write count, the storage's length and
        last cursor, ``index`` stored with the rows (and, as with TorchRL's, not set in the caller's
        TensorDict, which its empty transform copies). What it leaves out is the TensorDict
        ``__setitem__`` and the locks: an ``extend`` of one transition takes 0.31 against 0.47 ms
        per env step in the training loop (docs/BENCHMARKS.md).
        The first rows (which build the storage), rows with keys the storage lacks or misses, and
        any buffer set up otherwise than :meth:`_plain` allows go through TorchRL's ``extend``.
        """
        storage, writer = self._storage, self._writer
        if kwargs or not (storage.initialized and self._plain() and type(writer) is TensorDictRoundRobinWriter):
            return super().extend(tensordicts, **kwargs)
        if not isinstance(tensordicts, TensorDictBase) or tensordicts.batch_dims != 1 or self.dim_extend:
            return super().extend(tensordicts)
        layout = self._storage_layout()
        try:  # every key of the rows, and no other, before anything is written
            sources = [(leaf, tensordicts.get(key)) for key, leaf in layout.written]
            data_keys = self._key_counts(tensordicts, layout.nested, besides="index")
        except (KeyError, AttributeError):
            return super().extend(tensordicts)
        if layout.index is None or data_keys != (layout.counts[0] - 1, *layout.counts[1:]):
            return super().extend(tensordicts)
        if tensordicts.get(self.priority_key, None) is not None:  # priorities for TorchRL to update
            return super().extend(tensordicts)
        n = len(tensordicts)
        cursor = writer._cursor
        capacity = storage._max_size_along_dim0(batched_data=tensordicts)
        index = torch.arange(cursor, cursor + n, dtype=torch.long, device=tensordicts.device or "cpu") % capacity
        writer._cursor = (cursor + n) % capacity
        writer._write_count += n
        storage._set_last_cursor(index)
        storage._get_new_len(tensordicts, index)
        write_at = index if n > 1 else cursor
        for leaf, value in sources:
            leaf[write_at] = value if n > 1 else value[0]
        layout.index[write_at] = index if n > 1 else index[0]
        writer._bump_generation(index, tensordicts)
        writer._mark_update_entities(index)
        self._sampler.extend(index)
        self._notify_replay_state_change()
        return index

    def _storage_layout(self) -> StorageLayout:
        """The storage's tensors by key, kept while the storage holds the same TensorDicts with the
        same keys (its writes and a state dict's load copy into the tensors in place; a new key, or a
        storage set up anew, is read again)."""
        rows, layout = self._storage._storage, self._layout
        if layout is None or layout.rows is not rows or layout.counts != self._key_counts(rows, layout.nested):
            top = [(key, value) for key, value in rows.items() if not isinstance(value, TensorDictBase)]
            nested = [(key, list(value.items())) for key, value in rows.items() if isinstance(value, TensorDictBase)]
            if any(isinstance(v, TensorDictBase) for _, leaves in nested for _, v in leaves):
                raise TypeError("ReplayBuffer's lean sample reads two levels of keys at most")
            written = [(key, leaf) for key, leaf in top if key != "index"]
            written += [((key, k), leaf) for key, leaves in nested for k, leaf in leaves]
            index = rows.get("index") if "index" in rows else None
            layout = self._layout = StorageLayout(rows, self._key_counts(rows, nested), top, nested, written, index)
        return layout

    @staticmethod
    def _key_counts(rows: TensorDictBase, nested: list, besides: str | None = None) -> tuple[int, ...]:
        """How many keys ``rows`` has at its top level (``besides`` not counted) and in each nested one."""
        top = rows.keys()
        return (len(top) - (besides is not None and besides in top), *(len(rows.get(key).keys()) for key, _ in nested))


def make_replay_buffer(cfg: BufferConfig, device: torch.device) -> ReplayBuffer:
    """Replay memory D of ``cfg.size`` transitions, sampled in minibatches of ``cfg.batch_size``."""
    return ReplayBuffer(storage=LazyTensorStorage(cfg.size, device=device), batch_size=cfg.batch_size)


def prefill_min_steps(cfg: PrefillConfig) -> int:
    """The env steps a prefill stores at least: ``cfg.min_steps``, or ``episodes × steps`` when null."""
    return cfg.episodes * cfg.steps if cfg.min_steps is None else cfg.min_steps


def prefill_complete(cfg: PrefillConfig, steps: int, episodes: int, max_steps: int) -> bool:
    """Whether a prefill that has taken ``steps`` env steps in ``episodes`` episodes is done: it has
    ``cfg.episodes`` episodes and :func:`prefill_min_steps` steps, or the run's whole budget."""
    if steps >= max_steps:
        return True
    return episodes >= cfg.episodes and steps >= prefill_min_steps(cfg)


def prefill(
    buffer: TensorDictReplayBuffer,
    env: EnvBase,
    cfg: PrefillConfig,
    max_steps: int,
    *,
    done: tuple[int, int] = (0, 0),
    should_stop: Callable[[], bool] | None = None,
) -> tuple[int, int]:
    """Store uniformly random episodes before training (the study's sec. 4.2: 50 × 500 steps).

    Each episode runs until the env ends it or ``cfg.steps`` steps have passed (stored then as
    truncated, as the env's own time limit would mark it: not bootstrapped away, and an episode
    boundary for whatever reads episodes from the buffer); episodes follow
    until there are ``cfg.episodes`` of them and at least :func:`prefill_min_steps` env steps (the
    last episode is not cut short). Actions are drawn uniformly from the action spec's box
    (``env.rollout`` without a policy).

    Args:
        buffer: the replay buffer to fill.
        env: a dedicated env (its state is consumed).
        cfg: episodes and the step cap per episode.
        max_steps: the run's env-step budget; prefill never exceeds it.
        done: ``(env_steps, episodes)`` already taken by a prefill that a stop cut short.
        should_stop: asked between episodes; the prefill returns early when it says so (a stop
            signal then waits for one episode at most, not for the whole prefill).

    Returns:
        ``(env_steps, episodes)`` taken by the prefill, ``done`` included
        (:func:`prefill_complete` says whether it finished).
    """
    steps, episodes = done
    while not prefill_complete(cfg, steps, episodes, max_steps):
        if should_stop is not None and should_stop():
            break
        rollout = transitions(env.rollout(min(cfg.steps, max_steps - steps), break_when_any_done=True))
        if not rollout["next", "done"][-1].item():  # cut at cfg.steps (or the budget): a time limit's truncation
            rollout["next", "truncated"][-1] = True
            rollout["next", "done"][-1] = True
        buffer.extend(rollout)
        steps += rollout.numel()
        episodes += 1
    return steps, episodes


# The most env steps a collector runs without returning: a stop signal waits for this many at most,
# whatever frames_per_batch is (the latencies measured are in docs/RESUMING.md).
MAX_CHUNK = 1000


def collection_chunk(frames_per_batch: int) -> int:
    """The env steps a collector yields at a time: ``frames_per_batch`` itself up to
    :data:`MAX_CHUNK`, else its largest divisor that is at most that (a batch is then a whole
    number of chunks, collected with the same policy: the same transitions as one batch)."""
    if frames_per_batch <= MAX_CHUNK:
        return frames_per_batch
    return next(d for d in range(MAX_CHUNK, 0, -1) if frames_per_batch % d == 0)


def make_collector(
    cfg: CollectorConfig,
    env_cfg: EnvConfig,
    policy: ProbabilisticActor,
    *,
    seed: int,
    total_frames: int,
    time_limit: int,
    device: torch.device,
) -> StepCollector | Collector:
    """The training collector, acting with the stochastic policy: ``cfg.kind`` is ``lean``
    (:class:`~sacpipe.collector.StepCollector`) or ``torchrl`` (TorchRL's ``Collector``). It
    yields chunks of :func:`collection_chunk` frames, which the trainer gathers into batches of
    ``cfg.frames_per_batch``. TorchRL's ``Collector`` rounds ``total_frames`` up to a whole
    number of chunks: its last chunk may hold more frames than were asked for.

    Both hold the very ``policy`` module that the loss trains (same device), so no weight
    synchronisation is needed between updates. Episodes run to ``time_limit`` until a training
    session sets ``collector_episode_limit(collector).max_steps``.

    Args:
        cfg: the ``collector`` node.
        env_cfg: the ``env`` node.
        policy: the actor.
        seed: the collector env's seed.
        total_frames: env steps to collect (the lean collector's last chunk is short).
        time_limit: the longest episode any session asks for (the env is built with it).
        device: the policy's device.
    """
    if cfg.kind == "lean":
        space = policy.spec["action"].space
        return StepCollector(
            env_cfg,
            policy_net(policy),
            TanhSquash(space.low, space.high),
            seed=seed,
            frames_per_batch=collection_chunk(cfg.frames_per_batch),
            total_frames=total_frames,
            time_limit=time_limit,
            device=device,
        )
    env_cfg = with_episode_limit(env_cfg, time_limit)
    return Collector(
        partial(make_env, env_cfg, seed=seed),
        policy,
        frames_per_batch=collection_chunk(cfg.frames_per_batch),
        total_frames=total_frames,
        env_device="cpu",
        policy_device=device,
        storing_device=device,
        exploration_type=ExplorationType.RANDOM,
        auto_register_policy_transforms=False,  # the actor needs no env transform
    )


def collector_episode_limit(collector: StepCollector | Collector):
    """The object whose ``max_steps`` is the collector's episode length (sessions set it)."""
    return collector if isinstance(collector, StepCollector) else step_counter(collector.env)
