"""Reading runs back: which folders below a path are runs, what each run's files say, and labels
that tell runs apart. Shared by ``sacpipe.report``, ``sacpipe.plot`` and the resume.

Only reads (the run folder's layout is :mod:`sacpipe.rundir`), and a damaged file is named
(:class:`RunFileError`, with what to do) rather than failed on. A :class:`Run` reads each file
when first asked and once, so report and plot read only the files they use.
"""

from __future__ import annotations

import functools
import json
import sys
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from sacpipe.rundir import (
    ASIDE_DIR,
    CONFIG_FILE,
    CSV_DIR,
    HYDRA_DIR,
    HYDRA_FILE,
    LOCK_FILE,
    OVERRIDES_FILE,
    RESUMES_DIR,
    SUMMARY_FILE,
    RunLock,
)

# The overrides that name no setting (seed, threads, ...): Hydra leaves them out of a sweep's
# folder names. Read from a run's own record (.hydra/hydra.yaml) or, for a run without one, from
# sacpipe's conf/config.yaml, which sets them.
EXCLUDE_KEYS = "hydra.job.config.override_dirname.exclude_keys"
PACKAGE_CONFIG = Path(__file__).resolve().parent.parent / "conf" / "config.yaml"  # main's config_path="../conf"


class RunFileError(ValueError):
    """A file of a run directory that cannot be read as sacpipe writes it (cut short, edited)."""


class NoRunsError(ValueError):
    """Nothing to read (a bad path, no runs)."""


def read_text(path: Path) -> str:
    """A run file's text (bytes that are not UTF-8 replaced: the parsers then name the damage).

    Raises:
        RunFileError: if it cannot be read (no permission, a folder in its place).
    """
    try:
        return path.read_text(errors="replace")
    except OSError as err:
        raise RunFileError(
            f"{path}: cannot read it ({err.strerror or err}): give this user read access to the run's files "
            "(chmod -R u+rX RUN), or use a copy that it can read"
        ) from None


_CUT_SHORT_SAID: set[Path] = set()  # the files whose cut-short last row was reported (once each)


def read_scalar(run_dir: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, values)`` of metric ``name`` from a run's CSV record (empty when absent).

    The logger ends every row with a newline, so a last row without one was being written when
    the process stopped: it is left out (as the resume rewrites it), even where what was written
    of it parses (``1000,7`` of ``1000,77.0``), and stderr says so once per file.

    Raises:
        RunFileError: if another row is not ``step,value``.
    """
    path = run_dir / CSV_DIR / "scalars" / f"{name}.csv"
    if not path.is_file():
        return np.zeros(0), np.zeros(0)
    text = read_text(path)
    lines = text.splitlines()
    if text and not text.endswith("\n"):
        cut = lines.pop()
        if path not in _CUT_SHORT_SAID:
            _CUT_SHORT_SAID.add(path)
            print(f"sacpipe: {path}: its last row {cut[:40]!r} was cut short (no newline): left out", file=sys.stderr)
    rows = []
    for number, line in enumerate(lines, 1):
        fields = line.split(",")
        try:
            if len(fields) != 2:
                raise ValueError
            rows.append((float(fields[0]), float(fields[1])))
        except ValueError:
            raise RunFileError(
                f"{path}, line {number}: {line[:40]!r} is not a step,value row (the file is damaged: "
                "restore it, or resume the run from a checkpoint before that step, which writes it again)"
            ) from None
    table = np.asarray(rows, dtype=float).reshape(-1, 2)
    return table[:, 0], table[:, 1]


# The numbers of summary.json that report and resume compute with (sacpipe.records.summary).
SUMMARY_NUMBERS = (
    "env_steps",
    "episodes",
    "updates",
    "final_eval_return",
    "best_eval_return",
    "wall_time_s",
    "env_steps_per_s",
    "updates_per_s",
)


def _number_or_null(value: Any) -> bool:
    return value is None or (isinstance(value, int | float) and not isinstance(value, bool))


def read_summary(run_dir: Path) -> dict:
    """A run's ``summary.json`` ({} when it has none yet).

    Raises:
        RunFileError: if it cannot be read, is not a JSON object (cut short or edited) or holds a
            word where it keeps a number (:data:`SUMMARY_NUMBERS`).
    """
    path = run_dir / SUMMARY_FILE
    if not path.is_file():
        return {}
    text = read_text(path)
    try:
        summary = json.loads(text)
    except ValueError:
        summary = None
    what = "not a JSON object"
    if isinstance(summary, dict):
        wrong = [key for key in SUMMARY_NUMBERS if key in summary and not _number_or_null(summary[key])]
        if not wrong:
            return summary
        what = f"{wrong[0]} is {summary[wrong[0]]!r}, not a number"
    raise RunFileError(
        f"{path} is damaged ({what}): resume the run (resume={run_dir}), which writes it "
        "again, or remove it (the run then shows as stopped)"
    )


def read_config(run_dir: Path) -> dict:
    """A run's ``config.yaml`` ({} when absent).

    Raises:
        RunFileError: if it is not a YAML mapping (cut short or edited).
    """
    import yaml

    path = run_dir / CONFIG_FILE
    if not path.is_file():
        return {}
    try:
        config = yaml.safe_load(read_text(path))
    except yaml.YAMLError as err:
        config = err
    if not isinstance(config, dict):
        raise RunFileError(
            f"{path} is damaged (not a YAML mapping): restore it, or remove it (the config the run was "
            "started with is also in each of its checkpoints)"
        )
    return config


T = TypeVar("T")


def _read_hydra_yaml(file: Path, read: Callable[[Any], T]) -> T:
    """``read`` of the YAML ``file`` of Hydra's record, its failures named as damage."""
    from omegaconf import OmegaConf

    try:
        return read(OmegaConf.create(read_text(file)))
    except RunFileError:
        raise
    except Exception as err:  # OmegaConf's parse errors have no common base below Exception
        raise RunFileError(f"{file} is damaged ({type(err).__name__}): restore it, or remove it") from None


@functools.cache
def _package_exclude_keys() -> frozenset[str]:
    from omegaconf import OmegaConf

    return frozenset(str(key) for key in OmegaConf.select(OmegaConf.load(PACKAGE_CONFIG), EXCLUDE_KEYS))


def excluded_keys(run_dir: Path) -> frozenset[str]:
    """The override keys that name no setting, as Hydra had them for this run (:data:`EXCLUDE_KEYS`).

    Raises:
        RunFileError: if the run's ``.hydra/hydra.yaml`` cannot be read.
    """
    from omegaconf import OmegaConf

    file = run_dir / HYDRA_DIR / HYDRA_FILE
    if not file.is_file():
        return _package_exclude_keys()
    keys = _read_hydra_yaml(file, lambda node: OmegaConf.select(node, EXCLUDE_KEYS))
    return _package_exclude_keys() if keys is None else frozenset(str(key) for key in keys)


def task_overrides(run_dir: Path) -> list[str] | None:
    """The run's Hydra overrides (``.hydra/overrides.yaml``), those naming no setting dropped
    (:func:`excluded_keys`); None for a run without Hydra's record.

    Raises:
        RunFileError: if ``overrides.yaml`` or ``hydra.yaml`` cannot be read.
    """
    file = run_dir / HYDRA_DIR / OVERRIDES_FILE
    if not file.is_file():
        return None
    overrides = _read_hydra_yaml(file, lambda node: [str(o) for o in node])
    excluded = excluded_keys(run_dir)
    return [o for o in overrides if o.split("=", 1)[0] not in excluded and not o.startswith("hydra.")]


# The per-episode metrics (episode/<name>.csv) that Run.episode holds: those the figures show.
RUN_EPISODE_METRICS = ("return", "length", "reward_per_step", "alpha", "session")


@dataclass(eq=False)
class Run:
    """One run directory, read as far as asked: each file when first needed, and once.

    :meth:`read` reads parts now, so that a command names a damaged file before it writes anything.
    """

    path: Path
    setting: str  # its sweep setting: its folder below the sweep, less a seed<N> folder

    def read(self, *parts: str) -> Run:
        """Read ``parts`` (names of the properties below) now; returns the run.

        Raises:
            RunFileError: if a file they come from is damaged.
        """
        for part in parts:
            getattr(self, part)
        return self

    @cached_property
    def summary(self) -> dict:
        """Its ``summary.json`` ({} before its first end)."""
        return read_summary(self.path)

    @cached_property
    def config(self) -> dict:
        """Its resolved ``config.yaml`` ({} when absent)."""
        return read_config(self.path)

    @cached_property
    def overrides(self) -> list[str] | None:
        """The overrides of its command that name its setting (:func:`task_overrides`)."""
        return task_overrides(self.path)

    @cached_property
    def evals(self) -> list[tuple[int, float]]:
        """``(env step, deterministic eval return)`` of each evaluation."""
        return [(int(step), value) for step, value in zip(*read_scalar(self.path, "eval/return_mean"), strict=True)]

    @cached_property
    def reward_per_step(self) -> tuple[np.ndarray, np.ndarray]:
        """``(env step, training reward per sim step)`` of each episode, as logged at its end."""
        return read_scalar(self.path, "episode/reward_per_step")

    @cached_property
    def episode(self) -> dict[str, np.ndarray]:
        """:data:`RUN_EPISODE_METRICS`, one value per episode of ``episode/return`` (NaN for a metric
        the run logged fewer of)."""
        episode = {name: read_scalar(self.path, f"episode/{name}")[1] for name in RUN_EPISODE_METRICS}
        n = len(episode["return"])
        return {k: v[:n] if len(v) >= n else np.full(n, np.nan) for k, v in episode.items()}

    @cached_property
    def episode_steps(self) -> np.ndarray:
        """The env step (prefill included) at which each episode ended."""
        return read_scalar(self.path, "episode/return")[0]

    @property
    def status(self) -> str:
        """``running`` while a process trains in it (a resumed run's summary.json still holds the
        status it stopped with), else the summary's status; with no summary: ``running`` for a job
        that has not begun training, ``stopped`` for one that did and was killed."""
        if RunLock.held(self.path):
            return "running"
        if "status" in self.summary:
            return self.summary["status"]
        return "stopped" if (self.path / LOCK_FILE).exists() else "running"


def is_run_dir(path: Path) -> bool:
    """Whether ``path`` holds a run (or a job that has begun one)."""
    return (path / SUMMARY_FILE).is_file() or (path / CONFIG_FILE).is_file() or (path / HYDRA_DIR).is_dir()


def _inside_a_run(path: Path, root: Path) -> bool:
    """Whether ``path`` is a resume's Hydra record, ``RUN/resumes/<time>``, or a stopped run's files
    a sweep job set aside, ``RUN/set-aside/<time>``, rather than a run."""
    return any(
        parent.name in (RESUMES_DIR, ASIDE_DIR) and is_run_dir(parent.parent)
        for parent in path.parents
        if parent != root and root in parent.parents
    )


def find_runs(root: Path) -> list[Run]:
    """Every run below ``root`` (or ``root`` itself), with its setting's name: a sweep's
    ``ROOT/<setting>/seed<N>`` is of ``<setting>``; a single run is its own setting.

    Raises:
        NoRunsError: if ``root`` is not a directory or holds no run.
    """
    root = Path(root)
    if not root.is_dir():
        what = "a file" if root.exists() else "it does not exist"
        raise NoRunsError(
            f"{root} is not a directory ({what}): give a sweep's folder (SWEEP/<setting>/seed<N> below it) or a run's"
        )
    if is_run_dir(root):
        dirs = [root]
    else:
        dirs = sorted({p.parent for p in root.rglob("*") if p.name in (SUMMARY_FILE, HYDRA_DIR)})
    runs = []
    for path in dirs:
        if _inside_a_run(path, root):
            continue
        if path == root:
            setting = root.name
        else:
            rel = path.relative_to(root)
            setting = str(rel.parent) if rel.name.startswith("seed") and len(rel.parts) > 1 else str(rel)
        runs.append(Run(path, setting))
    if not runs:
        raise NoRunsError(
            f"no runs below {root} (no {SUMMARY_FILE}, {CONFIG_FILE} or {HYDRA_DIR}/): give the folder that a "
            "sweep (hydra.sweep.dir) or a run (hydra.run.dir) of sacpipe.main wrote into"
        )
    return runs


_ABSENT = object()  # a key a config does not have


def flatten(config: dict, prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"env.max_episode_steps": 100, ...}``: lists and empty mappings are values."""
    flat = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def override_text(value: Any) -> str:
    """A config value as a Hydra override writes it: ``null``, ``true``, ``[256,256]``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ",".join(override_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{override_text(v)}" for k, v in value.items()) + "}"
    return str(value)


def _number(value: Any) -> str:
    return f"{value:g}" if isinstance(value, int | float) and not isinstance(value, bool) else str(value)


def _alpha_words(flat: dict[str, Any]) -> str:
    if flat.get("alpha.mode") == "fixed":
        return f"fixed α = {_number(flat.get('alpha.value'))}"
    return f"auto α (init {_number(flat.get('alpha.init'))})"


# The study's choices, in the words a figure's legend gives them, by the config node each words.
# Their other keys are named as ``key=value`` only where they tell apart runs worded alike.
WORDING: dict[str, Callable[[dict[str, Any]], str]] = {
    "env": lambda flat: str(flat.get("env.name", "?")),
    "loss": lambda flat: str(flat.get("loss.name", "?")),
    "alpha": _alpha_words,
    "schedule": lambda flat: str(flat.get("schedule.name", "single")),
    "seed": lambda flat: f"seed {flat.get('seed', '?')}",
}


def config_facts(configs: Sequence[dict | None], exclude: Collection[str] = ()) -> list[list[tuple[str, str]] | None]:
    """The facts of each of several configs (a run's ``config.yaml``), for :func:`labels`: the
    :data:`WORDING` of each, and ``key=value`` for every other key whose value is not the same in
    all of them (an override that named no setting, such as a sweep's ``logger.group``, is in
    ``exclude``, as a key or a node above it). None for a config that is unknown or empty."""
    flats = [flatten(c) if c else None for c in configs]
    known = [f for f in flats if f is not None]

    def excluded(key: str) -> bool:
        return any(key == e or key.startswith(f"{e}.") for e in exclude)

    def text(value: Any) -> str:
        return json.dumps(value, sort_keys=True, default=str) if value is not _ABSENT else ""

    shown = []
    for key in sorted({k for f in known for k in f}):
        node = key.split(".")[0]
        if excluded(key) or node == "seed":
            continue
        # runs worded alike (by the key's node, if worded) that the key's value tells apart
        peers: dict[str, set[str]] = {}
        for flat in known:
            alike = WORDING[node](flat) if node in WORDING else ""
            peers.setdefault(alike, set()).add(text(flat.get(key, _ABSENT)))
        if any(len(values) > 1 for values in peers.values()):
            shown.append(key)
    out: list[list[tuple[str, str]] | None] = []
    for flat in flats:
        if flat is None:
            out.append(None)
            continue
        facts = [(node, word(flat)) for node, word in WORDING.items() if node != "seed"]
        facts += [(key, f"{key}={override_text(flat[key])}") for key in shown if key in flat]
        out.append([*facts, ("seed", WORDING["seed"](flat))])
    return out


def labels(facts: Sequence[Sequence[tuple[str, str]] | None], names: Sequence[str], sep: str) -> list[str]:
    """A label for each of several runs (or settings) that tells them apart: those of its facts
    that not all of them share, joined by ``sep``; its name where none are left or its facts are
    unknown (None). A fact is ``(what, text)``, e.g. ``("seed", "seed 0")``; one run alone keeps
    all of its facts."""
    known = [set(f) for f in facts if f is not None]
    common = set.intersection(*known) if len(known) > 1 else set()
    out = []
    for fact, name in zip(facts, names, strict=True):
        distinct = [text for what, text in fact or [] if (what, text) not in common]
        out.append(sep.join(distinct) if distinct else name)
    return out
