"""Evaluating a sweep's chunks over the devices (docs/model.md section 7).

Points are evaluated in chunks of a fixed size (`chunk` points per device, a multiple of LANES; the last
chunk padded with copies of the last point and the padding dropped), so there is one compile per chunk
shape and memory stays bounded by the chunk. The batch axis of each chunk is sharded over a mesh of the
devices (`jax.sharding`), and each device evaluates its shard with the same single-device program, so
the table does not depend on the device count: each point's arithmetic is independent of the others',
and the shard size is the same on any number of devices, while a partitioned (SPMD: jit or shard_map
over the mesh) program was measured to differ from the single-device one in the last bit. Other chunk
sizes agree to rounding (the last bit of a derivative may differ). The per-device programs compile
side by side, and stay cached for the process (`_EXECUTABLES`). Under `jax.distributed` the mesh spans
every process's devices; each process evaluates the shards on its own devices and gathers the table.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding

from tdyn.sweep.point import Plan, batched

# Points per device in a chunk come in multiples of LANES, the widest SIMD vector of doubles (AVX-512),
# so no point falls in a scalar remainder loop. A device's share of a chunk (its shard) has the same
# size on any number of devices, so the table's bits do not depend on the device count; other shard
# sizes may change the last bit of a derivative (measured: 8 against 16 points).
LANES = 8

# (plan, device, shard rows, fields, params structure, template shapes) -> compiled chunk function
_EXECUTABLES: dict = {}


def shard_rows(chunk: int, n: int) -> int:
    """Points per device per chunk: chunk, no more than the n points, rounded up to a multiple of LANES
    (the same on any number of devices)."""
    return -(-min(chunk, n) // LANES) * LANES


def batch_sharding(devices) -> NamedSharding:
    """The batch axis of a chunk laid out over a one-axis mesh of the devices."""
    return NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))


def local_devices(sharding: NamedSharding) -> list:
    return [d for d in sharding.mesh.devices.flat if d.process_index == jax.process_index()]


def executables(plan: Plan, base_on: dict, tmpl_on: dict, rows: int, n_fields: int) -> dict:
    """{device: compiled chunk function for a shard of rows points}: one single-device program per
    device, compiled side by side in threads (the compiler releases the GIL)."""
    fn = batched(plan)
    f = jnp.result_type(float)

    def build(d):
        key = (plan, d, rows, n_fields, jax.tree.structure(base_on[d]),
               tuple(a.shape for a in jax.tree.leaves(tmpl_on[d])))
        if key not in _EXECUTABLES:
            sd = SingleDeviceSharding(d)
            x = jax.ShapeDtypeStruct((rows, n_fields), f, sharding=sd)
            w = jax.ShapeDtypeStruct((rows,), f, sharding=sd)
            _EXECUTABLES[key] = fn.lower(base_on[d], tmpl_on[d], x, w).compile()
        return _EXECUTABLES[key]

    devices = list(base_on)
    if len(devices) == 1:
        return {devices[0]: build(devices[0])}
    with ThreadPoolExecutor(len(devices)) as pool:
        return dict(zip(devices, pool.map(build, devices)))


def _global(a: np.ndarray, sharding):
    """A jax.Array with this sharding from host data that every process holds in full."""
    a = np.asarray(a)
    return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])


def run_chunk(compiled: dict, base_on: dict, tmpl_on: dict, x: np.ndarray, four: np.ndarray, sharding):
    """One chunk: the points laid out over the mesh (NamedSharding over the batch axis), each device's
    shard evaluated by the single-device program (dispatched asynchronously, so the devices work in
    parallel), the shards assembled into global arrays (values [C, K], Jacobians [C, K, F])."""
    X, W = _global(x, sharding), _global(four, sharding)
    w_on = {s.device: s.data for s in W.addressable_shards}
    outs = [compiled[s.device](base_on[s.device], tmpl_on[s.device], s.data, w_on[s.device])
            for s in X.addressable_shards]
    C = x.shape[0]
    val = jax.make_array_from_single_device_arrays((C,) + outs[0][0].shape[1:], sharding, [o[0] for o in outs])
    jac = jax.make_array_from_single_device_arrays((C,) + outs[0][1].shape[1:], sharding, [o[1] for o in outs])
    return val, jac


def fetch(a) -> np.ndarray:
    """A global array on the host, gathered from every process under jax.distributed."""
    if jax.process_count() == 1:
        return np.asarray(a)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(a, tiled=True))
