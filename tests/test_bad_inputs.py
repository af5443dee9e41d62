"""The bad-input corpus (tests/bad_inputs.py; docs/model.md section 8): every case is refused with exit status
2, one line on stderr naming the cause, no traceback, nothing on stdout and no change in the working
folder; run in-process through tdyn.cli.main (every case fails before any model is compiled), and a few
through `python -m tdyn` to check the entry point end to end. Unambiguous inputs (a UTF-8 byte-order
mark) are accepted.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import bad_inputs as corpus
from bad_inputs import CASES, DIR, GOOD, LOCKED, ROOT, Link, Mode
from tdyn import cli

MEMORY_LIMIT = "8G"  # the refusals' limit, the same on every machine


def make_folder(work: Path, files: dict) -> list:
    """The case's folder: data/, tiny/ and the case's files; returns the lock descriptors it holds."""
    shutil.copytree(ROOT / "data", work / "data")
    shutil.copytree(GOOD, work / "tiny")
    (work / "tiny" / "dataset.toml").write_text(corpus.TINY_TOML)
    held = []
    for name, content in files.items():
        path = work / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if content is DIR:
            path.unlink(missing_ok=True)
            path.mkdir(exist_ok=True)
        elif content is LOCKED:
            fd = os.open(path, os.O_RDWR | os.O_CREAT)
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            os.write(fd, b"4242\n")
            held.append(fd)
        elif isinstance(content, Link):
            path.symlink_to(content.target)
        elif isinstance(content, Mode):
            if content.text is None:
                path.mkdir()
            else:
                path.write_text(content.text)
            path.chmod(content.mode)
        else:
            (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    return held


def snapshot(folder: Path) -> dict:
    """Every path under folder with its kind, size and modification time (symlinks not followed)."""
    out = {}
    for root, dirs, names in os.walk(folder):
        for n in dirs + names:
            p = os.path.join(root, n)
            st = os.lstat(p)
            out[os.path.relpath(p, folder)] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return out


def run_cli(argv) -> tuple:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(list(argv))
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def assert_one_line(rc, stdout: str, stderr: str, words) -> str:
    assert "Traceback" not in stderr, stderr
    lines = stderr.splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("tdyn: error: "), (rc, stderr)
    assert stdout == ""
    for w in words:
        assert w in lines[0], f"{w!r} not in {lines[0]!r}"
    return lines[0]


def test_the_corpus_covers_every_command_with_80_cases_or_more():
    commands = {c.argv[0] for c in CASES if c.argv}
    assert commands == {"simulate", "sweep", "study", "synth", "check", "fit", "report"}
    assert len(CASES) >= 80 and len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_in_one_line_and_nothing_changes(case, tmp_path, monkeypatch):
    if any(isinstance(v, Mode) for v in case.files.values()) and os.geteuid() == 0:
        pytest.skip("root reads any file")
    if any(str(a).startswith("/proc/") or a == "/dev/null" for a in case.argv) and not sys.platform.startswith("linux"):
        pytest.skip("Linux paths")
    work = tmp_path / "w"
    held = make_folder(work, case.files)
    monkeypatch.chdir(work)
    monkeypatch.setenv("TDYN_MEMORY_LIMIT", MEMORY_LIMIT)
    before = snapshot(work)
    try:
        rc, stdout, stderr = run_cli(case.argv)
    finally:
        for fd in held:
            os.close(fd)
    assert_one_line(rc, stdout, stderr, case.words)
    assert snapshot(work) == before


SUBPROCESS = ["--pedal 3", "400-digit mass", "report truncated", "--multistart 0"]


@pytest.mark.parametrize("case", [c for c in CASES if c.id in SUBPROCESS], ids=lambda c: c.id)
def test_the_command_itself_prints_one_line_and_no_traceback(case, tmp_path):
    work = tmp_path / "w"
    make_folder(work, case.files)
    env = {**os.environ, "TDYN_MEMORY_LIMIT": MEMORY_LIMIT, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "tdyn", *case.argv], capture_output=True, text=True, cwd=work,
                          env=env, timeout=120)
    assert_one_line(proc.returncode, proc.stdout, proc.stderr, case.words)


def test_a_byte_order_mark_is_accepted(tmp_path, monkeypatch):
    """A UTF-8 BOM on dataset.toml and on a CSV: the dataset checks as without one (column names clean)."""
    work = tmp_path / "w"
    make_folder(work, {"tiny/dataset.toml": b"\xef\xbb\xbf" + corpus.TINY_TOML.encode(),
                       "tiny/straight.csv": b"\xef\xbb\xbf" + corpus.STRAIGHT.encode()})
    monkeypatch.chdir(work)
    rc, stdout, stderr = run_cli(["check", "tiny"])
    assert rc == 0 and stdout.strip().endswith("ok"), stderr
    from tdyn.identify import dataset

    assert list(dataset.load("tiny").runs[0].channels) == ["front_axle_torque_Nm", "vehicle_speed_mps"]
    from tdyn.params import load_vehicle

    (work / "v.toml").write_bytes(b"\xef\xbb\xbf" + corpus.VEHICLE.encode())
    assert float(load_vehicle(work / "v.toml").body.mass_kg) == 15900.0


@pytest.mark.parametrize("changes", [{}, {"adequacy": {}}], ids=["full", "no adequacy runs"])
def test_a_valid_fit_json_without_traces_is_reported(tmp_path, monkeypatch, changes):
    """Also with the empty adequacy of a fit with too few data to judge it (no runs, no warning)."""
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "fit.json").write_text(corpus.fit_json(**changes))
    monkeypatch.chdir(tmp_path)
    rc, stdout, stderr = run_cli(["report", "r"])
    assert rc == 0 and "ground.K_m" in stdout, stderr


@pytest.mark.parametrize("raised, rc, words", [
    (OSError(28, "No space left on device", "out/timeseries.csv"), 2, "tdyn: error: out/timeseries.csv: No space left"),
    (MemoryError("Unable to allocate 3.6 TiB"), 2, "tdyn: error: out of memory (Unable to allocate 3.6 TiB)"),
    (RuntimeError("a bug\nover two lines"), 3, "tdyn: internal error: RuntimeError: a bug over two lines"),
    (KeyboardInterrupt(), 130, "tdyn: interrupted"),
])
def test_what_the_input_did_not_cause_is_one_line_too(monkeypatch, raised, rc, words):
    def fail(args):
        raise raised

    monkeypatch.setattr(cli.identification, "cmd_check", fail)
    code, stdout, stderr = run_cli(["check", "tiny"])
    assert code == rc and stderr.splitlines() == [stderr.strip()] and stderr.startswith(words), stderr
    if rc == 3:
        monkeypatch.setenv("TDYN_TRACEBACK", "1")
        with pytest.raises(RuntimeError):
            cli.main(["check", "tiny"])
