"""Traced programs kept on disk (tdyn.programs, docs/model.md section 5): a warm process loads the
program instead of tracing it, gets the same bits, and never takes a program traced for other
arguments, another static configuration or other sources; a program for several devices compiles
once and is moved to the others with the bits of its own compile."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tdyn import programs


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A fresh programs folder (beside a compilation cache folder in tmp_path) and an empty memory, as
    in a new process."""
    monkeypatch.setattr(programs, "_folder", lambda: tmp_path / "programs")
    monkeypatch.setattr(programs, "_EXPORTED", {})
    monkeypatch.setattr(programs, "_COMPILED", {})
    monkeypatch.setattr(programs, "_PER_DEVICE", {})
    return tmp_path / "programs"


def _counted():
    traces = []

    def fun(x, p):
        traces.append(1)
        return {"y": jnp.sin(x) * p["a"] + p["b"]}, jnp.cumsum(x)

    return fun, traces


def _new_process():
    programs._EXPORTED.clear()
    programs._COMPILED.clear()
    programs._PER_DEVICE.clear()


def test_a_warm_process_loads_the_program_and_gets_the_same_bits(folder):
    fun, traces = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    cold = programs.compiled(fun, "static", x, p)(x, p)
    assert len(traces) == 1 and len(list(folder.glob("*.jaxexport"))) == 1
    _new_process()
    warm = programs.compiled(fun, "static", x, p)(x, p)
    assert len(traces) == 1  # not traced again
    direct = jax.jit(fun)(x, p)
    for a, b, c in zip(jax.tree.leaves(cold), jax.tree.leaves(warm), jax.tree.leaves(direct)):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


@pytest.mark.parametrize("change", ["static", "shape", "dtype", "tree", "sources"])
def test_other_arguments_static_or_sources_get_their_own_program(folder, monkeypatch, change):
    fun, traces = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    programs.compiled(fun, "static", x, p)
    _new_process()
    static = "static"
    if change == "static":
        static = "static2"
    elif change == "shape":
        x, p = jnp.linspace(0.0, 3.0, 8), {"a": p["a"], "b": jnp.arange(8.0)}
    elif change == "dtype":
        x = x.astype(jnp.float32)
    elif change == "tree":
        p = {"a": p["a"], "b": p["b"], "c": jnp.zeros(1)}
    else:
        monkeypatch.setattr(programs, "_sources", lambda: "an edited source tree")
    y, _ = programs.compiled(fun, static, x, p)(x, p)
    assert len(traces) == 2 and len(list(folder.glob("*.jaxexport"))) == 2
    np.testing.assert_array_equal(y["y"], jnp.sin(x) * p["a"] + p["b"])


def test_describe_prints_arrays_in_full_and_floats_to_their_last_digit():
    big = np.arange(5000.0)
    other = big.copy()
    other[2500] += 1e-9
    assert programs.describe(big) != programs.describe(other)
    third = np.full(3, 1.0 / 3.0)
    assert programs.describe(third) != programs.describe(np.nextafter(third, 1.0))
    assert programs.describe((0.1 + 0.2,)) != programs.describe((0.3,))


def test_an_unreadable_program_is_traced_again_and_rewritten(folder):
    fun, traces = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    programs.compiled(fun, "static", x, p)
    (path,) = folder.glob("*.jaxexport")
    path.write_bytes(path.read_bytes()[:100])  # a write cut short
    _new_process()
    with pytest.warns(UserWarning, match=f"{path.name}: unreadable stored program"):
        y, _ = programs.compiled(fun, "static", x, p)(x, p)
    assert len(traces) == 2
    np.testing.assert_array_equal(y["y"], jnp.sin(x) * p["a"] + p["b"])
    _new_process()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        programs.compiled(fun, "static", x, p)
    assert len(traces) == 2  # the rewritten file loads


def test_the_folder_keeps_to_its_size_removing_the_least_recently_used_first(folder, monkeypatch):
    """A store over MAX_FOLDER_BYTES removes the files least recently written or loaded (a load
    refreshes a file's time), never the one just written nor another process's file being written."""
    import time

    fun, traces = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    made = []
    for static in ("a", "b"):
        programs.compiled(fun, static, x, p)
        made += [q for q in folder.glob("*.jaxexport") if q not in made]
    a, b = made
    monkeypatch.setattr(programs, "MAX_FOLDER_BYTES", a.stat().st_size + b.stat().st_size + a.stat().st_size // 2)
    old = time.time() - 1000.0
    os.utime(a, (old, old))
    os.utime(b, (old + 100.0, old + 100.0))  # b written after a
    partial = folder / f".{a.name}.x1.tmp"
    partial.write_bytes(a.read_bytes())
    os.utime(partial, (old - 100.0, old - 100.0))
    _new_process()
    programs.compiled(fun, "a", x, p)  # loaded, not traced: now the most recently used
    assert len(traces) == 2 and a.stat().st_mtime > old + 500.0
    programs.compiled(fun, "c", x, p)  # stored: over the limit, so b goes
    assert a.is_file() and not b.exists() and partial.is_file() and len(list(folder.glob("*.jaxexport"))) == 2
    _new_process()
    programs.compiled(fun, "b", x, p)
    assert len(traces) == 4  # b traced again


def test_a_program_called_on_other_arguments_is_refused(folder):
    fun, _ = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    run = programs.compiled(fun, "static", x, p)
    with pytest.raises(TypeError, match="compiled for"):
        run(x, {"a": p["a"]})


def test_without_a_folder_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(programs, "_folder", lambda: None)
    monkeypatch.setattr(programs, "_EXPORTED", {})
    monkeypatch.setattr(programs, "_COMPILED", {})
    monkeypatch.setattr(programs, "_PER_DEVICE", {})
    fun, traces = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    y, _ = programs.compiled(fun, "static", x, p)(x, p)
    np.testing.assert_array_equal(y["y"], jnp.sin(x) * p["a"] + p["b"])
    assert len(traces) == 1 and not list(tmp_path.rglob("*.jaxexport"))


def test_the_folder_sits_beside_the_compilation_cache():
    assert programs._folder() == Path(jax.config.jax_compilation_cache_dir).parent / "programs"


def test_a_folder_that_cannot_be_written_warns_and_the_run_goes_on(tmp_path, monkeypatch):
    blocked = tmp_path / "a file, not a folder"
    blocked.write_text("")
    monkeypatch.setattr(programs, "_folder", lambda: blocked / "programs")
    monkeypatch.setattr(programs, "_EXPORTED", {})
    monkeypatch.setattr(programs, "_COMPILED", {})
    monkeypatch.setattr(programs, "_PER_DEVICE", {})
    fun, _ = _counted()
    x, p = jnp.linspace(0.0, 3.0, 7), {"a": jnp.asarray(2.0), "b": jnp.arange(7.0)}
    with pytest.warns(UserWarning, match="cannot store the traced program"):
        y, _ = programs.compiled(fun, "static", x, p)(x, p)
    np.testing.assert_array_equal(y["y"], jnp.sin(x) * p["a"] + p["b"])


RELOCATION = r"""
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
from pathlib import Path
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from tdyn import programs

folder = Path(sys.argv[1]) / "programs"
programs._folder = lambda: folder
jax.config.update("jax_compilation_cache_dir", str(folder.parent / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
compiles = []
_compile = programs._compile
programs._compile = lambda program, specs: compiles.append(specs) or _compile(program, specs)

def fun(x, p):
    y = jax.lax.while_loop(lambda c: c[0] < 20, lambda c: (c[0] + 1, jnp.sin(c[1]) * p["a"] + p["b"]), (0, x))[1]
    return {"y": y}, jnp.cumsum(x)

devices = jax.devices()
data = {d: (jax.device_put(jnp.linspace(0.0, 3.0 + d.id, 64), d), jax.device_put({"a": 2.0, "b": jnp.arange(64.0)}, d))
        for d in devices}
direct = {d: jax.jit(fun)(*data[d]) for d in devices}

def run(case):
    programs._EXPORTED.clear()
    programs._COMPILED.clear()
    programs._PER_DEVICE.clear()
    compiles.clear()
    runs = programs.executables(programs.exported(fun, "static", *data[devices[0]]), data)
    for d in devices:
        out = runs[d](*data[d])
        assert all(a.devices() == {d} for a in jax.tree.leaves(out)), case
        for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(direct[d])):
            np.testing.assert_array_equal(a, b, err_msg=case)
    return len(compiles)

assert run("cold") == 1  # compiled for the first device, moved to the second
(stored,) = folder.glob("*.compiled")
assert run("warm") == 0  # both devices load the stored program
stored.unlink()  # JAX's cache holds the first device's program, which serialises without its code
assert run("deleted") == 2 and stored.is_file()  # the second device's compile is stored instead
assert run("warm again") == 0
stored.write_bytes(stored.read_bytes()[:1000])  # a write cut short; both programs in JAX's cache
assert run("unreadable") == 2
programs._relocated = lambda stored, device: None  # a JAX that cannot move a program
assert run("no move") == 2
print("ok")
"""


def test_a_program_compiles_once_for_all_devices_and_each_gets_the_bits_of_its_own_compile(tmp_path):
    """tdyn.programs.executables on two CPU devices: compiled once and moved to the other device (and
    loaded onto both in a later process, from the programs folder), with the results of a program
    compiled for each device. Without the stored program while JAX's compilation cache holds the
    first device's, the other device's compile is stored; an unreadable stored program, or a JAX
    that cannot move one, has each device compile (or load) its own."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    run = subprocess.run([sys.executable, "-c", RELOCATION, str(tmp_path)], capture_output=True, text=True,
                         timeout=300, env=env, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.strip() == "ok"
