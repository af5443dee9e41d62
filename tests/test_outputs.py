"""Output folders (tdyn/outputs.py, docs/model.md section 8.2): whole or absent after a kill at any point of
a job, temporaries cleaned by the next job, a refusal leaves the working folder as it was, one job at a
time per folder (a flock lock, stale locks taken over), and the checks made before anything runs.

A kill is a forked child that leaves by os._exit at the chosen moment, so no cleanup code runs, as
with SIGKILL; the real SIGKILL tests of the commands are in tests/test_kill.py.
"""

from __future__ import annotations

import contextlib
import os
import sys

import pytest

from tdyn import outputs
from tdyn.params import ParamError

# The forked child only touches files, never JAX, so JAX's warning about fork does not apply.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")

OLD = {"summary.json": "old summary", "timeseries.csv": "old csv"}
NEW = {"summary.json": "new summary", "timeseries.csv": "new csv", "timeseries.png": "new png"}


def tree(folder) -> dict:
    """{relative path: content} of every file under folder, hidden ones included."""
    out = {}
    for root, _, names in os.walk(folder):
        for n in names:
            p = os.path.join(root, n)
            out[os.path.relpath(p, folder)] = open(p, "rb").read().decode(errors="replace")
    return out


def job(out, files=NEW, command="simulate", **kw):
    with outputs.staged(out, command, **kw) as work:
        for name, text in files.items():
            (work / name).write_text(text)


def killed_at(point: str, out, step: int = 1) -> None:
    """Run job(out) in a forked child that dies (os._exit, no cleanup) at `point`: "replace" = the
    step-th os.replace of the commit, "body" = after the job's first file, "lock" = once locked."""
    pid = os.fork()
    if pid == 0:  # the child: die at the point
        calls = []
        real_replace = os.replace

        def replace(a, b):
            calls.append(1)
            if point == "replace" and len(calls) == step:
                os._exit(0)
            real_replace(a, b)

        outputs.os.replace = replace
        real_locked = outputs.locked

        @contextlib.contextmanager
        def locked(target, out_):
            with real_locked(target, out_):
                if point == "lock":
                    os._exit(0)
                yield

        outputs.locked = locked
        try:
            with outputs.staged(out, "simulate") as work:
                (work / "summary.json").write_text(NEW["summary.json"])
                if point == "body":
                    os._exit(0)
                for name, text in NEW.items():
                    (work / name).write_text(text)
        finally:
            os._exit(0)
    os.waitpid(pid, 0)


@pytest.mark.parametrize("point, step", [("lock", 1), ("body", 1), ("replace", 1), ("replace", 2)])
@pytest.mark.parametrize("existing", [False, True], ids=["new", "replacing"])
def test_a_kill_at_any_point_leaves_the_folder_whole_or_absent(tmp_path, point, step, existing):
    out = tmp_path / "run"
    if existing:
        job(out, OLD)
    killed_at(point, out, step)
    state = tree(out) if out.exists() else None
    assert state in ((None, OLD) if existing else (None, NEW)) + ((NEW,) if existing else ()), state
    job(out)  # the next job cleans up, or puts the old folder back and then replaces it
    assert tree(tmp_path) == {f"run/{k}": v for k, v in NEW.items()}


def test_a_kill_between_the_renames_restores_the_old_folder(tmp_path):
    out = tmp_path / "run"
    job(out, OLD)
    killed_at("replace", out, 2)
    assert not out.exists() and (tmp_path / ".run.old").is_dir()
    assert outputs.check(out, "simulate") == out
    with outputs.staged(out, "simulate"):
        assert tree(out) == OLD  # put back before the job runs
    assert tree(tmp_path) == {}  # the job wrote nothing: its folder replaces the old one


def test_a_refusal_leaves_the_working_folder_as_it_was(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    with pytest.raises(ParamError, match="no good"):
        with outputs.staged(out, "simulate") as work:
            (work / "summary.json").write_text("half")
            raise ParamError("no good")
    assert list(tmp_path.iterdir()) == []  # the parents it made are gone too
    job(tmp_path / "x", OLD)
    before = tree(tmp_path)
    with pytest.raises(ParamError):
        with outputs.staged(tmp_path / "x", "simulate") as work:
            raise ParamError("no good")
    assert tree(tmp_path) == before


def test_a_resumable_job_keeps_its_working_folder_for_resume(tmp_path):
    out = tmp_path / "fit"
    with pytest.raises(KeyboardInterrupt):
        with outputs.staged(out, "fit", resumable=True) as work:
            (work / "checkpoint.json").write_text("3")
            raise KeyboardInterrupt
    assert not out.exists() and (tmp_path / ".fit.partial" / "checkpoint.json").read_text() == "3"
    with outputs.staged(out, "fit", resume=True, resumable=True) as work:
        assert (work / "checkpoint.json").read_text() == "3"
        (work / "fit.json").write_text("{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit"]
    assert sorted(tree(out)) == ["checkpoint.json", "fit.json"]
    with pytest.raises(KeyboardInterrupt):
        with outputs.staged(out, "fit", resumable=True) as work:
            (work / "checkpoint.json").write_text("1")
            raise KeyboardInterrupt
    job(out, {"fit.json": "{}"}, "fit")  # a fresh fit: the old working folder is removed first
    assert tree(tmp_path) == {"fit/fit.json": "{}"}


def test_one_job_at_a_time_and_stale_locks_are_taken_over(tmp_path):
    out = tmp_path / "run"
    with outputs.staged(out, "simulate"):
        assert outputs.lock_holder(out) == str(os.getpid())
        for attempt in (lambda: outputs.check(out, "simulate"), lambda: job(out)):
            with pytest.raises(outputs.OutputError, match=f"another tdyn job \\(pid {os.getpid()}\\)"):
                attempt()
    assert not (tmp_path / ".run.lock").exists()
    (tmp_path / ".run.lock").write_text("999999999\n")  # left by a killed job: nobody holds it
    assert outputs.lock_holder(out) is None
    job(out)
    assert tree(tmp_path) == {f"run/{k}": v for k, v in NEW.items()}


@pytest.mark.parametrize("make, words", [
    (lambda t: (t / "out").write_text("x"), "is a file, not a folder"),
    (lambda t: (t / "f").write_text("x") and "f/out", "is a file, not a folder"),
    (lambda t: (t / "real").mkdir() or (t / "out").symlink_to(t / "real"), "is a symlink"),
    (lambda t: (t / "out").mkdir() or (t / "out" / "notes.txt").write_text("mine"), "notes.txt, which tdyn simulate"),
    (lambda t: (t / "out").mkdir() or (t / "out" / "sub").mkdir(), "holds sub"),
    (lambda t: ".", "is the current folder"),
    (lambda t: "..", "is the current folder or holds it"),
    (lambda t: "/", "name a folder to write"),
])
def test_check_refuses_what_it_cannot_replace(tmp_path, monkeypatch, make, words):
    monkeypatch.chdir(tmp_path)
    name = make(tmp_path)
    out = name if isinstance(name, str) else "out"
    before = tree(tmp_path)
    with pytest.raises(outputs.OutputError, match=words):
        job(out)
    assert tree(tmp_path) == before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_a_folder_that_cannot_be_made_is_one_line():
    with pytest.raises(outputs.OutputError, match="cannot"):
        job("/proc/tdyn-no-such/out")


def test_old_temporaries_inside_the_folder_count_as_ours(tmp_path):
    out = tmp_path / "run"
    job(out, {**OLD, ".timeseries.csv.abc123.tmp": "half"})
    job(out)
    assert tree(tmp_path) == {f"run/{k}": v for k, v in NEW.items()}
