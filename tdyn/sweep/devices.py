"""The devices that evaluate a sweep's parts (docs/model.md section 7, section 7.1).

Points are evaluated in parts of a fixed size (`chunk` points, a multiple of LANES; a group's last part
padded with copies of its last point and the padding dropped; tdyn.sweep.layout), so there is one
compile per part shape and memory stays bounded by the part. The parts are dealt over the global
device list in turn (`owner`: part i to device i mod D; under `jax.distributed` the list spans every
process's devices, in the runtime's order, the same on every process), and each device evaluates its
parts with the same single-device program, so the table does not depend on the device or process
count: each point's arithmetic is independent of the others', and the part size is the same on any
number of devices, while a partitioned (SPMD: jit or shard_map over a mesh) program was measured to
differ from the single-device one in the last bit. Other chunk sizes agree to rounding (the last bit
of a derivative may differ). The chunk program is traced once and kept on disk, compiled once for
the first device and moved to the others (tdyn.programs), and stays cached for the process.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.sharding import SingleDeviceSharding

from tdyn import programs
from tdyn.sweep.point import Plan, batched

# Points per device in a chunk come in multiples of LANES, the widest SIMD vector of doubles (AVX-512),
# so no point falls in a scalar remainder loop. A device's share of a chunk (its shard) has the same
# size on any number of devices, so the table's bits do not depend on the device count; other shard
# sizes may change the last bit of a derivative (measured: 8 against 16 points).
LANES = 8


def shard_rows(chunk: int, n: int) -> int:
    """Points per device per chunk: chunk, no more than the n points, rounded up to a multiple of LANES
    (the same on any number of devices)."""
    return -(-min(chunk, n) // LANES) * LANES


def owner(devices: list, part: int):
    """The device that evaluates a part: the parts are dealt over the global device list in turn."""
    return devices[part % len(devices)]


def local(devices: list) -> list:
    """The devices of this process among the global ones."""
    return [d for d in devices if d.process_index == jax.process_index()]


def executables(plan: Plan, base_on: dict, tmpl_on: dict, rows: int, n_fields: int) -> dict:
    """{device: compiled chunk function for a shard of rows points}: one single-device program,
    traced once (and kept on disk) and compiled once, for the first device, then moved to the others
    (tdyn.programs.executables)."""
    f = jnp.result_type(float)

    def args(d):
        sd = SingleDeviceSharding(d)
        return (base_on[d], tmpl_on[d], jax.ShapeDtypeStruct((rows, n_fields), f, sharding=sd),
                jax.ShapeDtypeStruct((rows,), f, sharding=sd))

    devices = list(base_on)
    return programs.executables(programs.exported(batched(plan), plan, *args(devices[0])),
                                {d: args(d) for d in devices})
