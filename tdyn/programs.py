"""Traced programs kept on disk, so that a warm run skips tracing (docs/model.md section 5).

JAX's persistent compilation cache keeps the compiled executables, but a new process must still
trace its Python functions and lower them before it can look one up there: the fit's Jacobian
program took 3.7 s to trace and 0.4 s to lower, a steady sweep's chunk program 2.4 s and 0.5 s,
against 1.0-1.4 s to load the executable. `exported` traces a function once, serialises the program
with jax.export (StableHLO) into a `programs` folder beside the compilation cache, and a later
process deserialises it instead of tracing. `executable` compiles an exported program for the
arguments' devices (from the compilation cache when it is warm).

A stored program's file name is a digest of everything its trace depends on: the `static` object
the caller traces against (its repr, arrays in full and floats to the last digit), the arguments'
tree, shapes, dtypes and sharding layouts (device counts, not device ids, so that one program serves
each device of a sweep), the sources of tdyn and tdyn.identify, and the versions of jax, jaxlib and
numpy with the float64 flag. An edited source file is a new digest, so a program is never stale. A
missing or unreadable file is traced again and rewritten (atomically); a folder that cannot be
written warns and the run goes on; with no compilation cache set (`jax_compilation_cache_dir`) or
in a multi-process job, nothing is written. Cold, warm or without a folder, the program compiled is
the same exported one, so the results are the same bits.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import sys
import threading
import warnings
from pathlib import Path

import jax
import jaxlib
import numpy as np

from tdyn.files import atomic_write_bytes

FORMAT = 1  # bump when the key or the file's layout changes
_EXPORTED: dict = {}  # digest -> jax.export.Exported, for this process
_COMPILED: dict = {}  # (digest, the arguments' shardings) -> compiled program
_LOCK = threading.Lock()


@functools.cache
def _sources() -> str:
    """sha256 of every .py file of tdyn and tdyn.identify (which installs from its own folder)."""
    folders = {Path(importlib.util.find_spec(name).origin).parent for name in ("tdyn", "tdyn.identify")}
    h = hashlib.sha256()
    for path in sorted({p for folder in folders for p in folder.rglob("*.py")}):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def describe(static) -> str:
    """repr of static with every array printed in full and every float to the digit that makes it unique."""
    with np.printoptions(threshold=sys.maxsize, floatmode="unique"):
        return repr(static)


def _layout(sharding) -> str:
    """A sharding without its device ids: the kind, the device count and the partition."""
    if sharding is None:
        return "unplaced"
    mesh = getattr(sharding, "mesh", None)
    shape = None if mesh is None else dict(mesh.shape)
    return f"{type(sharding).__name__}/{len(sharding.device_set)}/{getattr(sharding, 'spec', None)}/{shape}"


def _specs(leaves) -> list:
    return [jax.ShapeDtypeStruct(np.shape(a), a.dtype, sharding=getattr(a, "sharding", None),
                                 weak_type=getattr(a, "weak_type", False)) for a in leaves]


def _digest(static, tree, specs) -> str:
    parts = [FORMAT, _sources(), jax.__version__, jaxlib.__version__, np.__version__,
             jax.config.jax_enable_x64, jax.default_backend(), describe(static), str(tree),
             [(s.shape, str(s.dtype), s.weak_type, _layout(s.sharding)) for s in specs]]
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def _folder() -> Path | None:
    """The programs folder beside the compilation cache; None without one or in a multi-process job."""
    cache = jax.config.jax_compilation_cache_dir
    if cache is None or jax.process_count() > 1:
        return None
    return Path(cache).parent / "programs"


def _load(path: Path):
    if not path.is_file():
        return None
    try:
        return jax.export.deserialize(bytearray(path.read_bytes()))
    except Exception as err:  # a truncated or foreign file: trace again and overwrite it
        warnings.warn(f"{path}: unreadable stored program ({type(err).__name__}); tracing it again", stacklevel=3)
        return None


def _store(path: Path, exp) -> None:
    try:
        atomic_write_bytes(path, exp.serialize())
    except OSError as err:  # a read-only or full cache: the run goes on, the next one traces again
        warnings.warn(f"{path.parent}: cannot store the traced program ({err.strerror or err})", stacklevel=3)


def exported(fun, static, *args):
    """(digest, jax.export.Exported) of fun(*args) traced against static: from this process's memory,
    from the programs folder, or traced now (and stored). args: pytrees of arrays or
    jax.ShapeDtypeStruct; fun must return a tuple, list or dict of arrays."""
    leaves, tree = jax.tree.flatten(args)
    specs = _specs(leaves)
    digest = _digest(static, tree, specs)
    with _LOCK:
        if digest in _EXPORTED:
            return digest, _EXPORTED[digest]
        folder = _folder()
        path = None if folder is None else folder / f"{digest}.jaxexport"
        exp = None if path is None else _load(path)
        if exp is None:
            flat = lambda *xs: fun(*jax.tree.unflatten(tree, xs))
            exp = jax.export.export(jax.jit(flat))(*specs)
            if path is not None:
                _store(path, exp)
        _EXPORTED[digest] = exp
        return digest, exp


def executable(program, *args):
    """The exported program (`exported`'s pair) compiled for args (pytrees of arrays or
    jax.ShapeDtypeStruct, placed on their devices): a function of pytrees like args."""
    digest, exp = program
    leaves, tree = jax.tree.flatten(args)
    specs = _specs(leaves)
    key = (digest, tuple(s.sharding for s in specs))
    if key not in _COMPILED:
        _COMPILED[key] = jax.jit(exp.call).lower(*specs).compile()
    run = _COMPILED[key]

    def call(*xs):
        values, got = jax.tree.flatten(xs)
        if got != tree:
            raise TypeError(f"arguments of tree {got}, compiled for {tree}")
        return run(*values)

    return call


def compiled(fun, static, *args):
    """fun(*args) traced against static (`exported`) and compiled for args' devices (`executable`)."""
    return executable(exported(fun, static, *args), *args)
