"""Traced programs kept on disk, so that a warm run skips tracing (docs/model.md section 5).

JAX's persistent compilation cache keeps the compiled executables, but a new process must still
trace its Python functions and lower them before it can look one up there: the fit's Jacobian
program took 3.7 s to trace and 0.4 s to lower, a steady sweep's chunk program 2.4 s and 0.5 s,
against 1.0-1.4 s to load the executable. `exported` traces a function once, serialises the program
with jax.export (StableHLO) into a `programs` folder beside the compilation cache, and a later
process deserialises it instead of tracing. `executable` compiles an exported program for the
arguments' devices (from the compilation cache when it is warm). `executables` compiles one for
each of several CPU devices (a sweep's): it compiles once, for the first device, and loads the
machine code onto the others (on a 2-core machine two compiles side by side took 2.4 times as long
as one); the compiled program is kept in the folder too, so a later process loads it onto every
device.

A stored program's file name is a digest of everything its trace depends on: the `static` object
the caller traces against (its repr, arrays in full and floats to the last digit), the arguments'
tree, shapes, dtypes and sharding layouts (device counts, not device ids, so that one program serves
each device of a sweep), the sources of tdyn and tdyn.identify, and the versions of jax, jaxlib and
numpy with the float64 flag. An edited source file is a new digest, so a program is never stale. A
missing or unreadable file is traced again and rewritten (atomically); a folder that cannot be
written warns and the run goes on; with no compilation cache set (`jax_compilation_cache_dir`) or
in a multi-process job, nothing is written. Cold, warm or without a folder, the program compiled is
the same exported one, so the results are the same bits. A compiled program's file adds to that
digest the XLA flags, the platform and the CPU (model and feature flags) it was compiled for; it
is machine code, loaded as such, like the files of JAX's own cache.

The folder holds at most MAX_FOLDER_BYTES: each store removes the least recently used files (by
modification time, which every load refreshes) until the rest fit, so programs of older tdyn
versions and of shapes no longer run go first. A file removed while another process reads it is
traced or compiled again there.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import io
import os
import pickle
import platform
import sys
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jaxlib
import numpy as np
from jax.experimental import serialize_executable
from jaxlib import xla_client

from tdyn.files import atomic_write_bytes

FORMAT = 1  # bump when the key or the file's layout changes
MAX_FOLDER_BYTES = 512 * 2**20  # the programs folder's size; a sweep's compiled program is about 4 MB
_EXPORTED: dict = {}  # digest -> jax.export.Exported, for this process
_COMPILED: dict = {}  # (digest, shardings) -> (compiled program, whether XLA compiled it in this process)
_PER_DEVICE: dict = {}  # (digest, devices, the arguments' trees) -> [compiled program of each device]
CACHE_ASKED = "/jax/compilation_cache/compile_requests_use_cache"  # jax.monitoring events of the persistent cache
CACHE_HIT = "/jax/compilation_cache/cache_hits"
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


def _read(path: Path) -> bytes | None:
    """The file's bytes, its modification time set to now (`_prune` removes the least recently used
    first); None where it cannot be read (no such file, another process just removed it, no folder)."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    try:
        os.utime(path)
    except OSError:  # a read-only folder: the file stays as old as it was
        pass
    return data


def _load(path: Path):
    data = _read(path)
    if data is None:
        return None
    try:
        return jax.export.deserialize(bytearray(data))
    except Exception as err:  # a truncated or foreign file: trace again and overwrite it
        warnings.warn(f"{path}: unreadable stored program ({type(err).__name__}); tracing it again", stacklevel=3)
        return None


def _prune(folder: Path, keep: Path) -> None:
    """Remove the folder's least recently modified files until it holds at most MAX_FOLDER_BYTES,
    never `keep` (the file just written) nor another process's file being written (".*.tmp")."""
    try:
        entries = list(folder.iterdir())
    except OSError:  # the folder went meanwhile
        return
    files = []
    for p in entries:
        try:
            st = p.stat()
        except OSError:  # removed meanwhile
            continue
        if p.is_file() and not p.name.startswith("."):
            files.append((st.st_mtime, st.st_size, p))
    total = sum(size for _, size, _ in files)
    for _, size, p in sorted(files):
        if total <= MAX_FOLDER_BYTES:
            break
        if p == keep:
            continue
        try:
            p.unlink(missing_ok=True)
        except OSError:  # not ours to remove: it stays
            continue
        total -= size


def _store(path: Path, data: bytes, what: str) -> None:
    try:
        atomic_write_bytes(path, data)
    except OSError as err:  # a read-only or full cache: the run goes on, the next one makes it again
        warnings.warn(f"{path.parent}: cannot store the {what} program ({err.strerror or err})", stacklevel=3)
        return
    _prune(path.parent, path)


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
                _store(path, exp.serialize(), "traced")
        _EXPORTED[digest] = exp
        return digest, exp


class _Relocating(pickle.Unpickler):
    """Reads jax.experimental.serialize_executable's payload of a single-device program onto a given
    device: the executable is deserialised with that device's assignment, and every device the
    payload names is that device."""

    def __init__(self, payload: bytes, device):
        super().__init__(io.BytesIO(payload))
        self.device = device

    def persistent_load(self, pid):
        kind = pid[0]
        if kind == "exec":
            options = xla_client.CompileOptions()
            options.device_assignment = xla_client.DeviceAssignment.create(np.array([[self.device.id]]))
            return self.device.client.deserialize_executable(pid[1], xla_client.DeviceList((self.device,)), options)
        if kind == "device":
            return self.device
        if kind == "client":
            return self.device.client
        raise pickle.UnpicklingError(f"unknown persistent id {kind!r}")


@functools.cache
def _machine() -> str:
    """What a compiled program depends on beyond its digest: the XLA flags, the platform and the CPU."""
    cpu = Path("/proc/cpuinfo")
    lines = cpu.read_text().splitlines() if cpu.is_file() else []
    features = sorted({line for line in lines if line.startswith(("model name", "flags"))})
    return hashlib.sha256(repr([os.environ.get("XLA_FLAGS", ""), jax.devices()[0].client.platform_version,
                                platform.machine(), platform.processor(), features]).encode()).hexdigest()[:16]


def _serialized(run):
    """A freshly compiled program's (machine code, tree of its arguments, tree of its results) and
    their bytes, or (None, None) where this JAX cannot serialise it."""
    try:
        stored = serialize_executable.serialize(run)
        return stored, pickle.dumps(stored)
    except Exception:  # noqa: BLE001 (a JAX without it): each device compiles instead
        return None, None


def _read_compiled(path: Path | None):
    """The stored compiled program of `_serialized`, or None: no file, or an unreadable one (the next
    compile made here rewrites it)."""
    data = None if path is None else _read(path)
    if data is None:
        return None
    try:
        return pickle.loads(data)
    except Exception:  # noqa: BLE001 (a truncated or foreign file)
        return None


def _relocated(stored, device):
    """The compiled single-device program of `_serialized` loaded onto device, its machine code
    reused (a tenth of a compile; the same instructions, so the same bits), or None where this JAX
    does not read it. Only from a fresh compile: a program loaded from JAX's compilation cache
    serialises without its code (jaxlib 0.10: moved, it fails when it runs or returns other values;
    tests/test_programs.py), hence a store of its own."""
    try:
        payload, in_tree, out_tree = stored
        unloaded, args_info, no_kwargs = _Relocating(payload, device).load()
        return jax.stages.Compiled(unloaded.load(), [], in_tree.unflatten(args_info), out_tree, no_kwargs=no_kwargs)
    except Exception:  # noqa: BLE001 (a JAX-internal change): compile instead
        return None


def _compiled_here(lowered):
    """(lowered.compile(), whether XLA compiled it in this process): True where JAX's persistent
    compilation cache was asked and missed, or is not configured and was not asked; False where it
    hit, and where it is configured but the events that tell (jax.monitoring, this thread's) did not
    come."""
    events, thread = set(), threading.get_ident()

    def listen(event, **_):
        if threading.get_ident() == thread:
            events.add(event)

    jax.monitoring.register_event_listener(listen)
    try:
        run = lowered.compile()
    finally:
        jax.monitoring.unregister_event_listener(listen)
    configured = jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir is not None
    asked, hit = CACHE_ASKED in events, CACHE_HIT in events
    return run, (asked and not hit) or not (configured or asked or hit)


def _compile(program, specs):
    """(the exported program compiled for specs, whether XLA compiled it in this process), memoised;
    from the compilation cache when it is warm."""
    digest, exp = program
    key = (digest, tuple(s.sharding for s in specs))
    if key not in _COMPILED:
        _COMPILED[key] = _compiled_here(jax.jit(exp.call).lower(*specs))
    return _COMPILED[key]


def _checked(run, tree):
    def call(*xs):
        values, got = jax.tree.flatten(xs)
        if got != tree:
            raise TypeError(f"arguments of tree {got}, compiled for {tree}")
        return run(*values)

    return call


def executable(program, *args):
    """The exported program (`exported`'s pair) compiled for args (pytrees of arrays or
    jax.ShapeDtypeStruct, placed on their devices): a function of pytrees like args."""
    leaves, tree = jax.tree.flatten(args)
    return _checked(_compile(program, _specs(leaves))[0], tree)


def _per_device(program, specs: list, devices: list) -> list:
    """The program for each device's specs: the compiled program kept in the programs folder beside
    the traced one, loaded onto the devices side by side in threads (`_relocated`). Without it, the
    first device's program is compiled, and where XLA compiled it here (not loaded from JAX's cache,
    whose programs serialise without their machine code) it is stored and moved to the others; a
    device it cannot be moved to compiles its own, and the first such compile made here is stored.
    CPU devices only, where it was measured (they share the cores the compiles run on); other
    devices each compile their own, side by side."""
    if any(d.platform != "cpu" for d in devices):  # measured on CPU devices only: each compiles its own
        with ThreadPoolExecutor(len(devices)) as pool:
            return list(pool.map(lambda i: _compile(program, specs[i])[0], range(len(devices))))
    folder = _folder()
    path = None if folder is None else folder / f"{program[0]}-{_machine()}.compiled"
    stored = _read_compiled(path)
    missing = stored is None

    def compile_(i):
        nonlocal stored, missing
        run, here = _compile(program, specs[i])
        if missing and here:
            serialised, data = _serialized(run)
            with _LOCK:
                if missing and serialised is not None:
                    stored, missing = serialised, False
                    if path is not None:
                        _store(path, data, "compiled")
        return run

    def load(i):
        moved = None if stored is None else _relocated(stored, devices[i])
        return moved if moved is not None else compile_(i)

    first = [] if stored is not None else [compile_(0)]
    with ThreadPoolExecutor(len(devices)) as pool:
        return first + list(pool.map(load, range(len(first), len(devices))))


def executables(program, args_by_device: dict) -> dict:
    """{device: `executable` of the program for args_by_device[device]}, for arguments placed on that
    one device: compiled once and loaded onto every device (`_per_device`), memoised."""
    devices = list(args_by_device)
    flat = [jax.tree.flatten(args_by_device[d]) for d in devices]
    key = (program[0], tuple(devices), tuple(tree for _, tree in flat))
    if key not in _PER_DEVICE:
        _PER_DEVICE[key] = _per_device(program, [_specs(leaves) for leaves, _ in flat], devices)
    return {d: _checked(run, tree) for d, run, (_, tree) in zip(devices, _PER_DEVICE[key], flat)}


def compiled(fun, static, *args):
    """fun(*args) traced against static (`exported`) and compiled for args' devices (`executable`)."""
    return executable(exported(fun, static, *args), *args)
