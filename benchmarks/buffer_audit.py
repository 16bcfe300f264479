"""Audit the episode boundaries in runs' replay buffers (each run's newest verified checkpoint).

    python benchmarks/buffer_audit.py RUN_DIR [RUN_DIR ...]

For every stored transition, in the order they were written (a buffer that has not wrapped: its
``buffer.size`` at least the run's env steps), it checks that

* ``done`` is ``terminated or truncated``;
* there is a row for every env step and an end for every episode the run counted (its prefill's
  and its training's, from the checkpoint's run state);
* within an episode (not done) the next observation is the next row's observation: no transition
  crosses an episode boundary, at a resume either;
* after an episode's end the next row starts another (its observation is not the end's);
* a truncated episode is as long as one of the run's time limits (the prefill's ``steps``, each
  session's episode length) and no episode is longer;
* on Hopper-v5, Walker2d-v5 and Ant-v5, a row is terminated exactly when its next observation
  breaks the env's own health rule (its healthy ranges, read from the env): a fall is a
  termination, and nothing else is. (Hopper's velocity bound, ±100, lies beyond the observation's
  clip at ±10: a termination by it would show as one whose observation looks healthy.) It also
  counts the terminations by the condition they broke (on Ant: a fall, or the torso above its range).

Prints one line per check and run; exit status 1 if any check fails.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def z_conditions(z: np.ndarray, low: float, high: float) -> dict:
    """Hopper's and Walker2d's height range, open at both ends (an infinite bound is no condition)."""
    conditions = {f"z <= {low} (a fall)": low < z}
    if np.isfinite(high):
        conditions[f"z >= {high}"] = z < high
    return conditions


def health_conditions(env_id: str, kwargs: dict):
    """The env's health rule on next observations (an array of rows), as its named conditions (each
    True where it holds; healthy where all hold), or None where the observation does not carry what
    it reads (another env, or positions included)."""
    import gymnasium as gym

    if kwargs.get("exclude_current_positions_from_observation") is False:
        return None
    env = gym.make(env_id, **kwargs).unwrapped
    name = type(env).__name__
    if name == "HopperEnv":  # obs: qpos[1:] (z, angle, 3 joints), clip(qvel, ±10)
        (z0, z1), (a0, a1), (s0, s1) = env._healthy_z_range, env._healthy_angle_range, env._healthy_state_range
        return lambda o: {
            **z_conditions(o[:, 0], z0, z1),
            f"angle outside ({a0}, {a1})": (a0 < o[:, 1]) & (o[:, 1] < a1),
            f"a state outside ({s0}, {s1})": ((s0 < o[:, 1:]) & (o[:, 1:] < s1)).all(1),
        }
    if name == "Walker2dEnv":  # obs: qpos[1:] (z, angle, 6 joints), clip(qvel, ±10)
        (z0, z1), (a0, a1) = env._healthy_z_range, env._healthy_angle_range
        return lambda o: {
            **z_conditions(o[:, 0], z0, z1),
            f"angle outside ({a0}, {a1})": (a0 < o[:, 1]) & (o[:, 1] < a1),
        }
    if name == "AntEnv":  # obs: qpos[2:] (z first), qvel, contact forces
        z0, z1 = env._healthy_z_range
        return lambda o: {
            "not finite": np.isfinite(o).all(1),
            f"z < {z0} (a fall)": z0 <= o[:, 0],
            f"z > {z1} (the torso thrown up)": o[:, 0] <= z1,
        }
    return None


def audit(run_dir: Path) -> list[tuple[str, bool, str]]:
    """``(check, passed, what was found)`` for each check on the run's buffer."""
    import gymnasium as gym

    from sacpipe.checkpoint import find_checkpoint, read_json_component, read_tensors
    from sacpipe.runs import read_config

    cfg = read_config(run_dir)
    checkpoint = find_checkpoint(run_dir)
    rows = read_tensors(checkpoint)["replay_buffer"]
    obs, nxt = rows["observation"].double().numpy(), rows["next", "observation"].double().numpy()
    term, trunc, done = (
        rows["next", key].numpy().reshape(-1).astype(bool) for key in ("terminated", "truncated", "done")
    )
    n, steps = len(obs), int(checkpoint.name.rsplit("-", 1)[1])
    state = read_json_component(checkpoint, "run_state")
    if steps > cfg["buffer"]["size"]:  # the writer went round: the rows are no longer in the order they were written
        return [
            (f"{checkpoint.name}: the buffer went round ({n:,} rows for {steps:,} env steps)", False, "not audited")
        ]
    ends = np.flatnonzero(done)
    lengths = np.diff(np.r_[-1, ends])
    own = cfg["env"].get("max_episode_steps") or gym.spec(cfg["env"]["id"]).max_episode_steps
    limits = {cfg["prefill"]["steps"]}
    for session in cfg["schedule"]["sessions"]:
        limits.add(session.get("max_episode_steps") or own)
    prefilled, counted = state["prefill_steps"], state["prefill_episodes"] + state["episodes"]
    inside = ~done[:-1]
    same = np.all(nxt[:-1] == obs[1:], axis=1)
    checks = [
        ("a row for every env step", n == steps, f"{n:,} rows for {steps:,} env steps"),
        (
            "an end for every episode the run counted (prefill and training)",
            len(ends) == counted and int(done[:prefilled].sum()) == state["prefill_episodes"],
            f"{len(ends):,} ends; the run counted {state['prefill_episodes']} + {state['episodes']}",
        ),
        ("done is terminated or truncated", bool(np.array_equal(done, term | trunc)), f"{n:,} rows"),
        (
            "within an episode, the next observation is the next row's",
            bool(same[inside].all()),
            f"{int((~same[inside]).sum())} of {int(inside.sum()):,} rows differ",
        ),
        ("after an episode's end another starts", bool((~same[~inside]).all()), f"{len(ends):,} episode ends"),
        (
            f"truncated episodes end at a time limit ({', '.join(map(str, sorted(limits)))}), none longer",
            bool(set(lengths[trunc[ends]].tolist()) <= limits and lengths.max(initial=0) <= max(limits)),
            f"{int(trunc.sum())} truncated, {int(term.sum())} terminated; episode lengths "
            + (f"{lengths.min()}-{lengths.max()}, median {np.median(lengths):.0f}" if len(lengths) else "none ended"),
        ),
    ]
    rule = health_conditions(cfg["env"]["id"], dict(cfg["env"].get("kwargs") or {}))
    if rule is not None:
        conditions = rule(nxt)
        healthy = np.logical_and.reduce(list(conditions.values()))
        checks.append(
            (
                "terminated exactly where the next observation is unhealthy (the env's rule)",
                bool(np.array_equal(term, ~healthy)),
                f"{int((term & healthy).sum())} terminated yet healthy, {int((~term & ~healthy).sum())} unhealthy "
                "yet not terminated",
            )
        )
        broken = {what: int((term & ~holds).sum()) for what, holds in conditions.items()}
        checks.append(
            (
                "terminations by the condition they broke (one can break several)",
                None,
                ", ".join(f"{what}: {count:,}" for what, count in broken.items()),
            )
        )
    return [(f"{checkpoint.name}: {what}", ok, found) for what, ok, found in checks]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dirs", type=Path, nargs="+")
    args = parser.parse_args()
    failed = 0
    for run_dir in args.run_dirs:
        print(run_dir)
        for what, ok, found in audit(run_dir):
            failed += ok is False
            print(f"  {'info' if ok is None else 'ok  ' if ok else 'FAIL'} {what}: {found}")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
