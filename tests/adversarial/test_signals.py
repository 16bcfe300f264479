"""A stop signal in every phase of a run: honoured at once, and the run resumes exactly.

Each test sends SIGTERM to this process (in-process training, as ``python -m sacpipe.main``
runs it) at a known point of one phase: during the prefill, in the middle of a batch's
collection, in the middle of a batch's updates, inside an evaluation, during a checkpoint
write. The run must stop there (no more work of that phase after the signal), end
``"interrupted"`` with a checkpoint, and ``resume=`` must then end bitwise where a run that was
never stopped ends. Collection runs in chunks of 20 steps here (``MAX_CHUNK``), so that a
60-step batch has a middle; the uninterrupted run collects each batch at once.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import sacpipe.data
import sacpipe.evaluation
import sacpipe.trainer
from sacpipe.checkpoint import RunCheckpoints, checkpoints_in, read_tensors
from sacpipe.evaluation import evaluate_policy
from sacpipe.loggers import csv_texts
from sacpipe.resume import resumed_config
from sacpipe.trainer import Trainer, train
from sacpipe.validation import validate

from ..conftest import TINY, compose_config, read_scalar, run_module, train_inprocess

RUN = ["env=inverted_pendulum", *TINY, "total_steps=240", "collector.frames_per_batch=60", "eval.episodes=2"]
BATCH = 60


SENT = []


def as_at_a_terminal() -> None:
    """A child's SIGINT and SIGHUP as at a terminal (a child of a background job starts with
    SIGINT ignored, one of a ``nohup`` with SIGHUP ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


def python_run(args: list[str], **kwargs) -> subprocess.CompletedProcess:
    """``python ARGS`` to its end, SIGINT as at a terminal; ``kwargs`` as subprocess.run's."""
    kwargs = {"capture_output": True, "text": True, "timeout": 60, **kwargs}
    return subprocess.run([sys.executable, *args], preexec_fn=as_at_a_terminal, **kwargs)


def run_patched(module: str, args: list[str], patch: str) -> subprocess.CompletedProcess:
    """``python -m module ARGS`` (through runpy, from the repository root) after the code
    ``patch``: a patch that only this process sees, not the processes it starts."""
    from ..conftest import ROOT

    script = f"import runpy, sys\n{patch}\nsys.argv = [{module!r}, *{args!r}]\n"
    script += f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
    env = dict(os.environ, HYDRA_FULL_ERROR="0", WANDB_SILENT="true")
    return python_run(["-c", script], cwd=ROOT, env=env, timeout=120)


def interrupt_module(folder: Path, source: str, ready: str) -> tuple[int, str]:
    """``python -m`` a module of ``source`` (written into ``folder``), Ctrl-C'd once it prints
    the line ``ready``: its exit status and stderr."""
    (folder / "interrupted_module.py").write_text(source)
    proc = subprocess.Popen(
        [sys.executable, "-m", "interrupted_module"],
        cwd=folder,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=as_at_a_terminal,
    )
    if not select.select([proc.stdout], [], [], 60)[0]:  # never ready
        proc.kill()
    assert proc.stdout.readline() == ready + "\n", proc.communicate(timeout=60)[1]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err


def sigterm() -> None:
    """SIGTERM to this process, once per test (a second one would stop the run without a checkpoint)."""
    if not SENT:
        SENT.append(True)
        os.kill(os.getpid(), signal.SIGTERM)


@pytest.fixture(autouse=True)
def one_signal_per_test():
    SENT.clear()
    yield
    SENT.clear()


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    summary = train_inprocess(run_dir, RUN)
    assert summary["status"] == "completed" and summary["env_steps"] == 240
    return run_dir


def resume_and_compare(run_dir: Path, straight: Path) -> None:
    """``python -m sacpipe.main resume=RUN_DIR``, in-process; it must end where ``straight`` did."""
    checkpoint = checkpoints_in(run_dir / "checkpoints")[-1]
    cfg = resumed_config(checkpoint, compose_config([]), [], set())
    validate(cfg)
    summary = train(cfg, run_dir, resume_from=checkpoint)
    assert summary["status"] == "completed" and summary["env_steps"] == 240
    a = read_tensors(checkpoints_in(straight / "checkpoints")[-1])
    b = read_tensors(checkpoints_in(run_dir / "checkpoints")[-1])
    assert set(a) == set(b)
    for name in a:
        assert (a[name] == b[name]).all(), f"{name} differs from the uninterrupted run's"
    assert csv_texts(run_dir) == csv_texts(straight)
    assert summary["updates"] == read_summary(straight)["updates"]


def read_summary(run_dir: Path) -> dict:
    import json

    return json.loads((run_dir / "summary.json").read_text())


@pytest.fixture
def chunks_of_20(monkeypatch):
    monkeypatch.setattr(sacpipe.data, "MAX_CHUNK", 20)


def test_stop_during_prefill(straight, tmp_path, monkeypatch, chunks_of_20):
    stored = sacpipe.data.transitions

    def first_episode_then_signal(rollout):
        sigterm()  # during the first of two prefill episodes
        return stored(rollout)

    monkeypatch.setattr(sacpipe.data, "transitions", first_episode_then_signal)
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, RUN)
    assert summary["status"] == "interrupted" and summary["prefill_episodes"] == 1 and summary["updates"] == 0
    assert checkpoints_in(run_dir / "checkpoints"), "a stop during the prefill must leave a checkpoint"
    monkeypatch.setattr(sacpipe.data, "transitions", stored)
    resume_and_compare(run_dir, straight)


def test_stop_while_collecting_a_batch(straight, tmp_path, monkeypatch, chunks_of_20):
    stored, calls = sacpipe.trainer.transitions, []

    def signal_in_second_batch(data):
        calls.append(data.numel())
        if len(calls) == 5:  # the second chunk of the second batch
            sigterm()
        return stored(data)

    monkeypatch.setattr(sacpipe.trainer, "transitions", signal_in_second_batch)
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, RUN)
    assert summary["status"] == "interrupted"
    assert summary["env_steps"] == summary["prefill_steps"] + BATCH + 40  # no chunk collected after the signal
    assert summary["updates"] == BATCH  # the unfinished batch's updates wait for the rest of it
    monkeypatch.setattr(sacpipe.trainer, "transitions", stored)
    resume_and_compare(run_dir, straight)


def test_stop_during_a_batchs_updates(straight, tmp_path, monkeypatch, chunks_of_20):
    update = Trainer.update

    def signal_at_update_70(self, batch):
        if self.state["updates"] == 69:
            sigterm()
        return update(self, batch)

    monkeypatch.setattr(Trainer, "update", signal_at_update_70)
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, RUN)
    assert summary["status"] == "interrupted" and summary["updates"] == 70  # not one update after the signal
    monkeypatch.setattr(Trainer, "update", update)
    resume_and_compare(run_dir, straight)


def test_stop_during_an_evaluation(straight, tmp_path, monkeypatch, chunks_of_20):
    checks_after_signal = []

    def signal_at_third_step(env, policy, episodes, max_steps, should_stop):
        count = []

        def step():  # asked after each step
            count.append(1)
            if SENT:  # the run's own check, from the step after the signal on
                checks_after_signal.append(should_stop())
                return checks_after_signal[-1]
            if len(count) == 3:
                sigterm()
            return False

        return evaluate_policy(env, policy, episodes, max_steps, should_stop=step)

    monkeypatch.setattr(sacpipe.evaluation, "evaluate_policy", signal_at_third_step)
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, RUN)
    assert summary["status"] == "interrupted" and checks_after_signal == [True]  # stopped at the first check
    # An evaluation cut short is not an evaluation: no row, no final or best return.
    assert summary["final_eval_return"] is None and summary["best_eval_return"] is None
    assert not (run_dir / "metrics" / "scalars" / "eval" / "return_mean.csv").exists() or not read_scalar(
        run_dir, "eval/return_mean"
    )
    monkeypatch.setattr(sacpipe.evaluation, "evaluate_policy", evaluate_policy)
    resume_and_compare(run_dir, straight)


def test_stop_during_a_checkpoint_write(straight, tmp_path, monkeypatch, chunks_of_20):
    save, saves = RunCheckpoints.save, []

    def signal_then_save(self, step, **kwargs):
        saves.append(step)
        if len(saves) == 1:  # the first scheduled checkpoint
            sigterm()
        return save(self, step, **kwargs)

    monkeypatch.setattr(RunCheckpoints, "save", signal_then_save)
    run_dir = tmp_path / "run"
    summary = train_inprocess(run_dir, RUN)
    written = checkpoints_in(run_dir / "checkpoints")
    assert summary["status"] == "interrupted" and written[-1].name == f"checkpoint-{summary['env_steps']:012d}"
    assert summary["env_steps"] < 240
    monkeypatch.setattr(RunCheckpoints, "save", save)
    resume_and_compare(run_dir, straight)


def test_a_run_stopped_twice_in_its_prefill_says_to_start_again(tmp_path, monkeypatch):
    # The second signal stops at once, before any checkpoint: resume= cannot continue it, and a new
    # start in its folder must not send the user back to resume= (the dead end this replaced).
    from sacpipe.resume import ResumeError, resume_target
    from sacpipe.rundir import RunDirError
    from sacpipe.trainer import start

    stored = sacpipe.data.transitions

    def signal_twice(rollout):
        os.kill(os.getpid(), signal.SIGTERM)
        os.kill(os.getpid(), signal.SIGTERM)  # impatient: raises KeyboardInterrupt here
        return stored(rollout)

    monkeypatch.setattr(sacpipe.data, "transitions", signal_twice)
    run_dir = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train_inprocess(run_dir, RUN)
    assert read_summary(run_dir)["status"] == "interrupted" and not checkpoints_in(run_dir / "checkpoints")
    with pytest.raises(ResumeError, match="stopped before its first checkpoint, so there is nothing to resume"):
        resume_target(run_dir)
    with pytest.raises(RunDirError, match=r"nothing to resume: start it again with a new hydra\.run\.dir"):
        start(compose_config(RUN), run_dir)


@pytest.mark.parametrize(("sig", "times"), [(signal.SIGINT, 2), (signal.SIGTERM, 8)])
def test_a_storm_of_signals_ends_in_one_line_and_the_summary_names_the_checkpoint(tmp_path, sig, times):
    """Ctrl-C twice, or SIGTERM after SIGTERM: no traceback, no death by the default handler while
    the summary is written, and the summary and last line say where a resume goes on from."""
    import json
    import time

    from ..conftest import ROOT, run_module

    run_dir = tmp_path / "run"
    overrides = [*RUN, "total_steps=100000", "checkpoint.every=100", "eval.every=100000", f"hydra.run.dir={run_dir}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "sacpipe.main", *overrides], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 120
    while len(checkpoints_in(run_dir / "checkpoints")) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    for _ in range(times):
        proc.send_signal(sig)
        time.sleep(0.01)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (proc.returncode, err[-2000:])
    assert "Traceback" not in err, err[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    newest = checkpoints_in(run_dir / "checkpoints")[-1]
    assert summary["status"] == "interrupted"
    assert summary["last_checkpoint"] == str(newest.relative_to(run_dir)) and summary["last_checkpoint_step"] == int(
        newest.name[-12:]
    )
    if summary["env_steps"] != summary["last_checkpoint_step"]:
        assert f"a resume goes on from env step {summary['last_checkpoint_step']}" in err
    resumed = run_module("sacpipe.main", [f"resume={run_dir}", "total_steps=600"], timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"(env step {summary['last_checkpoint_step']})" in resumed.stderr


@pytest.mark.parametrize(
    ("argv0", "after", "code", "line"),
    [
        ("-m", "", 130, "sacpipe: interrupted while starting; nothing was run"),
        ("-m", "import sacpipe.signals; sacpipe.signals.loaded()", 3, "KeyboardInterrupt"),  # Python's own again
        ("prog.py", "", 3, "KeyboardInterrupt"),  # sacpipe imported by a program: its handler untouched
    ],
    ids=["while-loading", "once-loaded", "imported"],
)
@pytest.mark.parametrize("module", ["sacpipe.main", "other.tool"])
def test_ctrl_c_while_a_command_loads_ends_in_one_line(argv0: str, after: str, code: int, line: str, module: str):
    """``python -m sacpipe.X`` locates its module with sys.argv[0] == "-m": a SIGINT then (the
    imports take about a second) ends it without a traceback from inside an import."""

    orig = ["python", "-m", module] if argv0 == "-m" else ["python", argv0]
    if module == "other.tool":  # another package's -m command that imports sacpipe: Python's own handler
        code, line = 3, "KeyboardInterrupt"
    script = (
        f"import os, signal, sys, time; sys.argv[0] = {argv0!r}; sys.orig_argv = {orig!r}; import sacpipe; {after}\n"
        "try:\n    os.kill(os.getpid(), signal.SIGINT); time.sleep(5)\n"
        "except KeyboardInterrupt:\n    print('KeyboardInterrupt', file=sys.stderr); sys.exit(3)\n"
    )
    proc = python_run(["-c", script])
    assert (proc.returncode, proc.stderr.strip()) == (code, line), proc.stderr


LOADED = "import sacpipe.signals; sacpipe.signals.loaded()"  # an entry point's modules have loaded


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
@pytest.mark.parametrize(
    ("argv0", "after", "ignored", "code", "line"),
    [
        ("-m", "", False, 130, "sacpipe: interrupted while starting; nothing was run"),
        ("-m", LOADED, False, 3, "KeyboardInterrupt"),  # a Ctrl-C from now on
        ("-m", LOADED, True, 0, ""),  # ignored from the start (nohup): still
        ("-m", LOADED, "SIGINT", 3, "KeyboardInterrupt"),  # a background job
        ("prog.py", "", False, None, ""),  # sacpipe imported by a program: the default action, as before
    ],
    ids=["while-loading", "once-loaded", "ignored", "background", "imported"],
)
def test_sigterm_and_sighup_in_a_command_are_a_ctrl_c(sig, argv0, after, ignored, code, line):
    """A ``python -m sacpipe.X`` takes SIGTERM and SIGHUP as it takes a Ctrl-C, outside a run's own
    handler too: one line while it loads, a KeyboardInterrupt its phase handles once loaded, in a
    background job too (started with SIGINT ignored). A signal ignored when it started stays
    ignored; a program that imports sacpipe keeps its own."""
    orig = ["python", "-m", "sacpipe.main"] if argv0 == "-m" else ["python", argv0]
    script = (
        f"import os, signal, sys, time; sys.argv[0] = {argv0!r}; sys.orig_argv = {orig!r}; import sacpipe; {after}\n"
        f"try:\n    os.kill(os.getpid(), {int(sig)}); time.sleep(2)\n"
        "except KeyboardInterrupt:\n    print('KeyboardInterrupt', file=sys.stderr); sys.exit(3)\n"
    )

    def started():
        as_at_a_terminal()
        if ignored == "SIGINT":
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        else:
            signal.signal(sig, signal.SIG_IGN if ignored else signal.SIG_DFL)

    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, preexec_fn=started
    )
    assert (proc.returncode, proc.stderr.strip()) == (-sig if code is None else code, line), proc.stderr


def test_a_sigterm_during_an_evaluation_ends_it_in_one_line(tiny_run: Path):
    """``sacpipe.evaluate`` stopped by SIGTERM (a scheduler's time limit) mid-episode says what it
    had done, as after a Ctrl-C, instead of ending silently by the default action."""
    patch = as_a_command("sacpipe.evaluate") + (
        "import os, signal, time\nimport sacpipe.evaluation\n"
        "def stopped(*args, **kwargs):\n    os.kill(os.getpid(), signal.SIGTERM)\n    time.sleep(30)\n"
        "sacpipe.evaluation.evaluate_policy = stopped"
    )
    proc = run_patched("sacpipe.evaluate", [f"checkpoint={tiny_run}", "episodes=3"], patch)
    line = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    assert (proc.returncode, line) == (130, "sacpipe: interrupted after 0 of 3 episodes: no result"), proc.stderr


def test_sigterm_while_a_command_exits_still_ends_it():
    """Once a command has chosen its exit, a Ctrl-C is ignored (its status stands), but SIGTERM
    still ends it by the default action: an exit that hangs (a logger's teardown) can be stopped."""
    script = (
        "import atexit, os, signal, time\n"
        "from sacpipe.cli import command\nfrom sacpipe.signals import fail\n"
        "signal.signal(signal.SIGTERM, signal.default_int_handler)  # as a loaded command has it\n"
        "atexit.register(lambda: (os.kill(os.getpid(), signal.SIGINT), os.kill(os.getpid(), signal.SIGTERM),"
        " time.sleep(30)))\n"
        "command(lambda: fail('done', code=2))\n"
    )
    proc = python_run(["-c", script])
    assert (proc.returncode, proc.stderr.strip()) == (-signal.SIGTERM, "sacpipe: done"), proc.stderr


@pytest.mark.parametrize("code", [130, 2])
def test_a_ctrl_c_caught_inside_an_exec_still_exits_with_the_status_asked(tmp_path: Path, code: int):
    """A Ctrl-C that lands in an ``exec`` of a string (dataclasses and namedtuple exec their code while
    torch imports: ``evaluate``, interrupted as it loads its checkpoint, once ended with -2) and is
    caught: ``python -m`` ends with fail's status, not by SIGINT."""
    source = (
        "from sacpipe.signals import fail\n"
        "try:\n    exec('print(\"ready\", flush=True)\\nwhile True: pass')\n"
        f"except KeyboardInterrupt:\n    fail('interrupted', code={code})\n"
    )
    status, err = interrupt_module(tmp_path, source, "ready")
    assert (status, err.strip()) == (code, "sacpipe: interrupted"), err


@pytest.mark.parametrize("where", ["make", "load_env_creator"])
@pytest.mark.parametrize(
    ("module", "line"),
    [
        ("sacpipe.main", "sacpipe: interrupted before training started; nothing of a run was changed"),
        ("sacpipe.evaluate", "sacpipe: interrupted before the evaluation started; nothing of a run was changed"),
    ],
)
def test_a_ctrl_c_an_extension_turned_into_an_import_error_is_a_ctrl_c(
    tmp_path: Path, tiny_run: Path, module: str, line: str, where: str
):
    """A Ctrl-C while MuJoCo's extension loads comes out of its import as pybind11's ``ImportError:
    initialization failed``, raised from the KeyboardInterrupt: it was reported as an env that
    cannot be made (status 2). It is a Ctrl-C, whether it comes from ``gymnasium.make`` or from
    ``load_env_creator`` in sacpipe's check of ``env.kwargs``, which swallowed it (the run went on)."""
    patch = (
        "import gymnasium\nimport gymnasium.envs.registration as registration\n"
        f"owner = registration if {where!r} == 'load_env_creator' else gymnasium\n"
        f"original = getattr(owner, {where!r})\n"
        "def interrupted(*args, **kwargs):\n"
        f"    setattr(owner, {where!r}, original)  # the first call only: sacpipe's own, for load_env_creator\n"
        "    try:\n        raise KeyboardInterrupt\n"
        "    except KeyboardInterrupt as err:  # as pybind11's module init turns it\n"
        "        raise ImportError('initialization failed') from err\n"
        f"setattr(owner, {where!r}, interrupted)"
    )
    run_dir = tmp_path / "run"
    args = [*TINY, "env=inverted_pendulum", f"hydra.run.dir={run_dir}"] if module == "sacpipe.main" else []
    args += [f"checkpoint={tiny_run}", "episodes=1"] if module == "sacpipe.evaluate" else []
    proc = run_patched(module, args, patch)
    assert (proc.returncode, proc.stderr.strip().splitlines()[-1]) == (130, line), proc.stderr[-3000:]
    assert not (run_dir / "checkpoints").exists()


def as_a_command(module: str) -> str:
    """Code that gives ``sys.argv`` what ``python -m MODULE`` has while it locates the module, for
    a patch that imports sacpipe before ``runpy`` runs it (sacpipe then takes the stop signals)."""
    return f"import sys\nsys.argv[0] = '-m'\nsys.orig_argv = [sys.executable, '-m', {module!r}]\n"


@pytest.mark.parametrize(
    ("kind", "sig"),
    [
        ("new run", signal.SIGINT),
        ("resume", signal.SIGINT),
        ("sweep job", signal.SIGINT),
        ("new run", signal.SIGTERM),
        ("sweep job", signal.SIGHUP),
    ],
    ids=["new run", "resume", "sweep job", "new run SIGTERM", "sweep job SIGHUP"],
)
def test_a_stop_signal_after_the_set_up_before_the_run_takes_the_signals(tmp_path, kind, sig):
    """Between ``start`` (the run's folder set up) and ``Trainer.run`` (which takes the signals),
    a stop signal is one Ctrl-C to Python, not the second one, and the line says what is left: for
    a sweep job, the sweep to run again, which starts the job again (a new ``hydra.run.dir`` is no
    way on for it). SIGTERM and SIGHUP are stops like Ctrl-C, not a death by their default action
    that leaves a half-made folder without a word."""
    run_dir, sweep = tmp_path / "run", tmp_path / "sweep"
    args = {
        "new run": [*RUN, f"hydra.run.dir={run_dir}"],
        "resume": [f"resume={run_dir}", "total_steps=300"],
        "sweep job": ["--multirun", *RUN, f"hydra.sweep.dir={sweep}"],
    }[kind]
    if kind == "resume":
        train_inprocess(run_dir, RUN)
    patch = as_a_command("sacpipe.main") + (  # Trainer.run interrupted before it takes the signals
        "import os, time\nimport sacpipe.trainer\n"
        f"def interrupted(self):\n    assert not self.started\n    os.kill(os.getpid(), {int(sig)})\n"
        "    time.sleep(30)\n"
        "sacpipe.trainer.Trainer.run = interrupted"
    )
    proc = run_patched("sacpipe.main", args, patch)
    line = proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else ""
    assert proc.returncode == 130, proc.stderr[-3000:]
    setting_up = "sacpipe: interrupted while the run was being set up, before it trained: "
    if kind == "resume":
        continued = f"continue with: python -m sacpipe.main resume={run_dir}"
        assert line == f"sacpipe: interrupted before training started; {continued}"
    elif kind == "new run":
        assert line == setting_up + f"start it again with a new hydra.run.dir, or remove {run_dir} and start it there"
    else:
        go_on = f"run the sweep's command again with hydra.sweep.dir={sweep}"
        assert line == setting_up + f"{go_on}: this job starts again, what it wrote set aside"
        (job,) = [p.parent for p in sweep.glob("*/seed*/config.yaml")]
        again = run_patched("sacpipe.main", args, "")  # as the line says
        assert again.returncode == 0 and read_summary(job)["status"] == "completed", again.stderr[-3000:]
        (aside,) = (job / "set-aside").iterdir()
        assert sorted(path.name for path in aside.iterdir()) == [".hydra", "config.yaml", "metrics", "run.json"]


@pytest.mark.parametrize("sweep", [False, True], ids=["one run", "sweep"])
def test_a_ctrl_c_as_a_finished_run_lets_go_of_its_folder_leaves_its_end(tmp_path, sweep):
    """A Ctrl-C after ``Trainer.run`` returned (the run's lock being let go) is not "a second
    signal without a final checkpoint": the run had completed. One run ends as it would have; in a
    sweep the Ctrl-C stops the sweep there (not swallowed, the next job not started), and the line
    says how to go on."""
    run_dir, sweep_dir = tmp_path / "run", tmp_path / "sweep"
    patch = (  # the Ctrl-C lands as the run's lock is let go, after the run
        "import sacpipe.rundir\n"
        "let_go = sacpipe.rundir.RunLock.__exit__\n"
        "def interrupted(self, *exc):\n"
        "    let_go(self, *exc)\n"
        "    if (self.path.parent / 'summary.json').exists():\n        raise KeyboardInterrupt\n"
        "sacpipe.rundir.RunLock.__exit__ = interrupted"
    )
    args = (
        ["--multirun", *RUN, "seed=0,1", f"hydra.sweep.dir={sweep_dir}"]
        if sweep
        else [*RUN, f"hydra.run.dir={run_dir}"]
    )
    proc = run_patched("sacpipe.main", args, patch)
    if not sweep:
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "signal" not in proc.stderr and read_summary(run_dir)["status"] == "completed"
        return
    (job,) = [path.parent for path in sweep_dir.glob("*/seed*/summary.json")]
    assert read_summary(job)["status"] == "completed" and job.name == "seed0"
    stopped = f"interrupted as the job in {job} ended (completed at 240 env steps): the sweep stopped; to go on, "
    line = proc.stderr.strip().splitlines()[-1]
    assert (proc.returncode, line) == (
        130,
        f"sacpipe: {stopped}run the sweep's command again with hydra.sweep.dir={sweep_dir}",
    )


@pytest.mark.parametrize("where", ["job set-up", "between jobs"])
def test_a_ctrl_c_before_a_sweeps_next_job_trains_says_how_the_sweep_goes_on(tmp_path, where):
    """A Ctrl-C before a sweep job trains (its env and networks being built, or Hydra launching
    it) stops the sweep, and the line says how to go on; the command it names then runs the jobs
    left (the first one, completed, is not run again)."""
    sweep_dir = tmp_path / "sweep"
    patch = {  # the second job interrupted before it trains
        "job set-up": "import sacpipe.trainer\nbuild = sacpipe.trainer.start\ncalls = []\n"
        "def interrupted(*args, **kwargs):\n    calls.append(1)\n"
        "    if len(calls) == 2:\n        raise KeyboardInterrupt\n    return build(*args, **kwargs)\n"
        "sacpipe.trainer.start = interrupted",
        # (Hydra's plugin scan loads its launcher's module again: it takes run_job from here)
        "between jobs": "import hydra.core.utils as launcher\n"
        "launch = launcher.run_job\ncalls = []\n"
        "def interrupted(*args, **kwargs):\n    calls.append(1)\n"
        "    if len(calls) == 2:\n        raise KeyboardInterrupt\n    return launch(*args, **kwargs)\n"
        "launcher.run_job = interrupted",
    }[where]
    args = ["--multirun", *RUN, "seed=0,1", f"hydra.sweep.dir={sweep_dir}"]
    proc = run_patched("sacpipe.main", args, patch)
    go_on = f"run the sweep's command again with hydra.sweep.dir={sweep_dir}"
    line = {
        "job set-up": "interrupted before training started; nothing of a run was changed; "
        f"the sweep stopped (to go on, {go_on})",
        "between jobs": f"interrupted between the sweep's jobs: the sweep stopped; to go on, {go_on}",
    }[where]
    assert (proc.returncode, proc.stderr.strip().splitlines()[-1]) == (130, f"sacpipe: {line}"), proc.stderr[-3000:]
    assert [path.parent.name for path in sweep_dir.glob("*/seed*/summary.json")] == ["seed0"]
    again = run_patched("sacpipe.main", args, "")
    assert again.returncode == 0, again.stderr[-3000:]
    ended = {path.parent.name: read_summary(path.parent)["status"] for path in sweep_dir.glob("*/seed*/summary.json")}
    assert ended == {"seed0": "completed", "seed1": "completed"} and "already completed" in again.stderr


def test_a_sweep_stopped_by_a_ctrl_c_lists_the_jobs_that_failed_before(tmp_path):
    """A Ctrl-C that stops a sweep ends it before the end where its failed and refused jobs are
    listed: they are listed all the same, and its notes file is not left in the sweep's folder."""
    sweep_dir = tmp_path / "sweep"
    patch = (  # the first job fails as its env is made (no such model file); the second is interrupted
        "import sacpipe.trainer\n"
        "made, calls = sacpipe.trainer.start, []\n"
        "def interrupted(*args, **kwargs):\n"
        "    calls.append(1)\n"
        "    if len(calls) == 1:\n        return made(*args, **kwargs)\n"
        "    raise KeyboardInterrupt\n"
        "sacpipe.trainer.start = interrupted"
    )
    kwarg = "+env.kwargs.xml_file=missing.xml,inverted_pendulum.xml"
    args = ["--multirun", *RUN, kwarg, f"hydra.sweep.dir={sweep_dir}"]
    proc = run_patched("sacpipe.main", args, patch)
    (failed,) = sweep_dir.glob("*xml_file=missing.xml*/seed0")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 130 and "the sweep stopped" in lines[-3], proc.stderr[-3000:]
    assert lines[-2:] == [
        "sacpipe: of the sweep's jobs before it stopped, 1 failed (each job's line above says why):",
        f"sacpipe:   failed: {failed}",
    ]
    assert not list(sweep_dir.glob(".sacpipe-jobs-*"))


@pytest.mark.parametrize("interrupted", [False, True], ids=["refused", "Ctrl-C"])
def test_a_folder_that_cannot_be_left_as_it_was_is_said_beside_the_reason(tmp_path, interrupted):
    """A refused or interrupted command puts its output folder back as it was; where that fails
    (a folder made read-only meanwhile), one line says so, and the reason the command stopped is
    still the one told, with its status (it was told as a folder Hydra could not make)."""
    run_dir = tmp_path / "run"
    patch = (
        "import sacpipe.rundir, sacpipe.validation\n"
        "def denied(self):\n    raise PermissionError(13, 'Permission denied', str(self.folder / 'main.log'))\n"
        "sacpipe.rundir.FolderGuard.restore = denied\n"
        + (
            "def interrupted(cfg):\n    raise KeyboardInterrupt\nsacpipe.validation.validate = interrupted\n"
            if interrupted
            else ""
        )
    )
    args = [*RUN, f"hydra.run.dir={run_dir}", "total_steps=-1"]
    proc = run_patched("sacpipe.main", args, patch)
    lines = proc.stderr.strip().splitlines()
    said = f"sacpipe: could not leave {run_dir} as it was ({run_dir / 'main.log'}: Permission denied)"
    assert said in lines, proc.stderr[-3000:]
    if interrupted:
        assert (proc.returncode, lines[-1]) == (
            130,
            "sacpipe: interrupted before training started; no run was started there",
        )
    else:
        assert proc.returncode == 2 and lines[-1].startswith("sacpipe: invalid config: total_steps=-1")


@pytest.mark.parametrize(("command", "code", "line"), [(True, 3, "KeyboardInterrupt"), (False, 0, "")])
def test_a_ctrl_c_python_drops_in_a_finalizer_comes_back(command: bool, code: int, line: str):
    """Python drops a KeyboardInterrupt raised in a finalizer or an import lock's callback ("Exception
    ignored in"): a ``python -m sacpipe.X`` gets it back as the Ctrl-C it was; a program that
    imports sacpipe keeps Python's behaviour."""

    argv0, orig = ("-m", ["python", "-m", "sacpipe.main"]) if command else ("prog.py", ["python", "prog.py"])
    script = (
        f"import sys, time; sys.argv[0] = {argv0!r}; sys.orig_argv = {orig!r}; import sacpipe, sacpipe.signals\n"
        "sacpipe.signals.loaded()\n"
        "class Finalized:\n    def __del__(self):\n        raise KeyboardInterrupt\n"
        "try:\n    Finalized(); time.sleep(2)\n"
        "except KeyboardInterrupt:\n    print('KeyboardInterrupt', file=sys.stderr); sys.exit(3)\n"
    )
    proc = python_run(["-c", script])
    assert proc.returncode == code, proc.stderr
    assert (proc.stderr.strip() == line) if command else ("Exception ignored" in proc.stderr), proc.stderr


@pytest.mark.parametrize(
    ("work", "status", "line"),
    [
        ("None", 0, ""),
        ("fail('refused')", 2, "sacpipe: refused"),
        ("fail('stopped', code=130)", 130, "sacpipe: stopped"),
        ("unwinding()", 2, "sacpipe: refused"),
    ],
    ids=["success", "refusal", "interrupted", "refusal unwinding"],
)
def test_a_ctrl_c_while_a_finished_command_exits_leaves_its_status(tmp_path: Path, work: str, status: int, line: str):
    """Once a command's work is over (``sacpipe.cli.command``: done, or ended by ``fail``), a Ctrl-C
    during Python's exit (its finalizers take a few tenths of a second after torch), or while the
    exit ``fail`` chose unwinds (``finally`` blocks, Hydra's), is ignored: no traceback, and the
    status it chose, not a SIGINT's."""
    source = (
        "import atexit, time\nfrom sacpipe.cli import command\nfrom sacpipe.signals import fail\n"
        "def unwinding():\n"
        "    try:\n        fail('refused')\n"
        "    finally:\n        print('exiting', flush=True); time.sleep(3)\n"
        "atexit.register(lambda: (print('exiting', flush=True), time.sleep(0 if 'unwinding' in %r else 3)))\n"
        f"command(lambda: {work})\n"
    ) % work
    code, err = interrupt_module(tmp_path, source, "exiting")
    assert (code, err.strip()) == (status, line), err


PARALLEL = ["--multirun", "env=inverted_pendulum", *TINY, "total_steps=1500", "hydra/launcher=joblib"]


def stopped_while_two_jobs_train(args: list[str], sweep_dir: Path, jobs: str, sig: int, to: str) -> str:
    """``python -m sacpipe.main ARGS`` sent ``sig`` (to its process group, or to it alone) once two
    of its job folders (``jobs``, a glob in ``sweep_dir``) hold a checkpoint; asserts it ends in
    the line that says the sweep stopped, status 130, and returns its stderr."""
    from ..conftest import ROOT

    proc = subprocess.Popen(
        [sys.executable, "-m", "sacpipe.main", *args],
        cwd=ROOT,
        env=dict(os.environ, HYDRA_FULL_ERROR="0", WANDB_SILENT="true"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=as_at_a_terminal,
        start_new_session=True,  # its own process group, as a terminal's job has
    )
    pattern = f"{jobs}/checkpoints/*"
    deadline = time.time() + 120
    while len({path.parents[1] for path in sweep_dir.glob(pattern)}) < 2 and time.time() < deadline:
        time.sleep(0.1)
    (os.killpg if to == "group" else os.kill)(proc.pid, sig)
    _, err = proc.communicate(timeout=120)
    go_on = f"run the sweep's command again with hydra.sweep.dir={sweep_dir}"
    assert (proc.returncode, err.strip().splitlines()[-1]) == (130, f"sacpipe: the sweep stopped; to go on, {go_on}"), (
        err[-3000:]
    )
    assert "Traceback" not in err, err[-3000:]
    return err


@pytest.mark.parametrize(
    ("sig", "to", "jobs", "workers"),
    [(signal.SIGINT, "group", 2, 3), (signal.SIGTERM, "sweep", 4, 2)],
    ids=["ctrl-c, a worker idle", "kill, jobs queued"],
)
def test_a_stop_signal_stops_a_parallel_sweeps_jobs_with_a_checkpoint(
    tmp_path: Path, sig: int, to: str, jobs: int, workers: int
):
    """A sweep whose jobs train in joblib's workers: a Ctrl-C (to every process of the command, as
    a terminal sends it, an idle worker's too) or a SIGTERM to the sweep's process alone (``kill
    PID``) stops each running job with its checkpoint, starts none of the jobs queued behind them,
    and ends the sweep in one line; its command run again continues the stopped jobs and runs the
    others. (joblib killed its workers at once on the Ctrl-C, and the SIGTERM left them training on
    without their sweep.)"""
    sweep_dir = tmp_path / "sweep"
    seeds = ",".join(str(n) for n in range(jobs))
    args = [*PARALLEL, f"seed={seeds}", f"hydra.launcher.n_jobs={workers}", f"hydra.sweep.dir={sweep_dir}"]
    err = stopped_while_two_jobs_train(args, sweep_dir, "*/seed*", sig, to)
    assert "Error executing job" not in err, err[-3000:]  # under sacpipe's sweeper, a stopped job returns
    queued = f", {jobs - 2} not started" if jobs > 2 else ""
    assert f"as the sweep stopped, 2 interrupted{queued} (" in err, err[-3000:]
    ended = {path.parent.name: read_summary(path.parent) for path in sweep_dir.glob("*/seed*/summary.json")}
    assert sorted(ended) == ["seed0", "seed1"], err[-3000:]
    for summary in ended.values():
        assert summary["status"] == "interrupted" and summary["last_checkpoint_step"] == summary["env_steps"] < 1500
    assert not list(sweep_dir.glob(".sacpipe-*"))  # the sweep's notes and stop file
    if to == "group":
        return
    again = run_module("sacpipe.main", args, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    ended = {path.parent.name: read_summary(path.parent) for path in sweep_dir.glob("*/seed*/summary.json")}
    assert {job: (s["status"], s["resumes"]) for job, s in ended.items()} == {
        "seed0": ("completed", 1),
        "seed1": ("completed", 1),
        "seed2": ("completed", 0),
        "seed3": ("completed", 0),
    }


def test_a_stopped_parallel_optuna_search_launches_no_more_trials(tmp_path: Path):
    """Optuna's sweeper launches trials batch after batch, with what the last ones returned: once a
    stop has ended its running trials, it launches no more (it went on launching trials that did not
    start, then failed with no completed trial)."""
    sweep_dir = tmp_path / "search"
    args = [
        "hparams_search=halfcheetah_optuna",
        *PARALLEL[1:],
        "hydra.sweeper.n_trials=6",
        "hydra.sweeper.n_jobs=2",
        "hydra.launcher.n_jobs=2",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    err = stopped_while_two_jobs_train(args, sweep_dir, "trial*", signal.SIGTERM, "sweep")
    assert "as the sweep stopped, 2 interrupted (" in err, err[-3000:]
    trials = {path.name: read_summary(path)["status"] for path in sweep_dir.glob("trial*")}
    assert trials == {"trial0": "interrupted", "trial1": "interrupted"}, err[-3000:]


def test_a_parallel_sweeps_second_signal_and_its_jobs_own_view(tmp_path: Path, monkeypatch):
    """The sweep's process: a first stop signal writes the stop file its jobs read, a SIGHUP behind
    it asks for nothing more, a second signal is a KeyboardInterrupt (joblib then ends its workers
    at once). A job: the sweep has stopped once that file is there (its own stop writes it too), or
    once the sweep's process is gone; the sweep's own process is not a job."""
    import sacpipe.sweep as cli

    stop = cli.SweepStop(tmp_path / "sweep" / ".sacpipe-jobs-x.stop")
    stop.start()
    try:
        assert os.environ[cli.SWEEP_STOP_ENV] == f"{os.getpid()}:{stop.stop_file}"
        cli.parallel_sweep.cache_clear()
        assert cli.parallel_sweep() is None and not cli.sweep_stopped()  # the sweep's own process
        os.environ[cli.SWEEP_STOP_ENV] = f"{os.getppid()}:{stop.stop_file}"  # as its workers have it (end() removes it)
        cli.parallel_sweep.cache_clear()
        assert cli.parallel_sweep() == (os.getppid(), stop.stop_file)
        for value in (f"x:{stop.stop_file}", f"{os.getppid()}", f"{os.getpid()}:{stop.stop_file}"):  # none of a worker
            os.environ[cli.SWEEP_STOP_ENV] = value
            cli.parallel_sweep.cache_clear()
            assert cli.parallel_sweep() is None
        cli.parallel_sweep.cache_clear()
        stop(signal.SIGTERM, None)
        assert stop.stop_file.exists()
        stop(signal.SIGHUP, None)  # systemd: SIGTERM, then SIGHUP
        with pytest.raises(KeyboardInterrupt):
            stop(signal.SIGINT, None)
    finally:
        assert cli.SweepStop.end() is stop and cli.SweepStop.end() is None  # once
    assert stop.signals == [signal.SIGTERM, signal.SIGINT] and stop.killed and stop.stopped
    assert not stop.stop_file.exists() and cli.SWEEP_STOP_ENV not in os.environ
    assert signal.getsignal(signal.SIGTERM) is not stop
    cli.parallel_sweep.cache_clear()
    for parent, stopped in ((os.getppid(), False), (os.getppid(), True), (os.getpid(), False)):  # not its parent: gone
        monkeypatch.setattr(cli, "parallel_sweep", lambda parent=parent: (parent, stop.stop_file))
        if stopped:
            cli.stop_sweep()  # as a job stopped by a signal of its own stops its sweep
        assert cli.sweep_stopped() == (stopped or parent != os.getppid())
        stop.stop_file.unlink(missing_ok=True)
