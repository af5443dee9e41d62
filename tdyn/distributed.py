"""Multi-process runs on JAX's own multi-controller runtime (docs/model.md section 7.1): starting it, and
the two points where the processes of a job meet (a barrier, a gather of host arrays).

Every process runs the same command; `start` calls `jax.distributed.initialize`, which detects SLURM,
Open MPI and Kubernetes-style launches, or takes the coordinator's address, the process count and this
process's id. After it `jax.devices()` lists every process's devices, in the same order on every
process. The runtime's heartbeat watches the processes: when one stops (killed, preempted, crashed),
a process that meets the others at a barrier or gather fails at once and raises ProcessLost, which the
command line turns into one line; a process still computing is ended by the runtime itself once the
lost process has missed its heartbeats for `heartbeat_s`, with the runtime's line "Terminating process
because the JAX distributed service detected fatal errors". On the CPU the collectives need gloo
(`jax.config.update("jax_cpu_collectives_implementation", "gloo")`, set by the entry point before
`start`, as `tdyn` does).
"""

from __future__ import annotations

import itertools

import jax
import numpy as np

from tdyn.params import ParamError

HEARTBEAT_S = 60  # a process that sends no heartbeat for this long is taken for dead [s]
INIT_TIMEOUT_S = 300  # how long the processes wait for each other at the start [s]


class ProcessLost(RuntimeError):
    """Another process of the job stopped (its connection closed, or it missed its heartbeats)."""


def start(coordinator: str | None = None, processes: int | None = None, process_id: int | None = None,
          heartbeat_s: int = HEARTBEAT_S) -> None:
    """Join the job: jax.distributed.initialize with the coordinator "HOST:PORT", the number of processes
    and this process's id (all None: detected from SLURM, Open MPI or the cluster's environment).
    ParamError (argument "distributed") when the runtime cannot start, e.g. no launcher detected and
    no coordinator given, or the other processes did not come within INIT_TIMEOUT_S."""
    try:
        jax.distributed.initialize(coordinator, processes, process_id, initialization_timeout=INIT_TIMEOUT_S,
                                   heartbeat_timeout_seconds=int(heartbeat_s))
    except (ValueError, RuntimeError) as err:
        detail = " ".join(str(err).split())[:300]
        raise ParamError(f"could not start JAX's distributed runtime (coordinator {coordinator or 'detected'}, "
                         f"{processes or 'detected'} processes, process id {process_id if process_id is not None else 'detected'}): "
                         f"{detail}", "distributed") from None


def _lost(what: str, err: Exception) -> ProcessLost:
    detail = " ".join(str(err).split())[:200]
    return ProcessLost(f"process {jax.process_index()} of {jax.process_count()}: another process stopped during "
                       f"{what} ({detail})")


BARRIER_TIMEOUT_MS = 7 * 24 * 3600 * 1000  # a barrier waits for slow peers as long as the job runs [ms]
_BARRIERS = itertools.count()  # every process meets the barriers in one order: the k-th has one id everywhere


def barrier(name: str) -> None:
    """Wait until every process of the job gets here (nothing to wait for in a single process);
    ProcessLost when one has stopped.

    The wait is the coordination service's barrier (the runtime's key-value service), not a device
    collective: a gloo collective gives up when a peer comes more than about two minutes later (its
    rendezvous timeout), which one process compiling or fitting a bigger share easily is. A lost
    peer still ends the wait, through the heartbeat. JAX exposes that barrier only on its private
    distributed client (jax._src.distributed), hence the import."""
    if jax.process_count() == 1:
        return
    from jax._src import distributed as runtime

    try:
        runtime.global_state.client.wait_at_barrier(f"{name}#{next(_BARRIERS)}", BARRIER_TIMEOUT_MS)
    except Exception as err:  # the runtime reports a lost peer as ValueError or JaxRuntimeError
        raise _lost(f"the barrier {name!r}", err) from None


def gather(a: np.ndarray) -> np.ndarray:
    """[processes, ...]: the same-shaped host array of every process, stacked in process order. The
    processes meet at a barrier first, so the collective starts with every peer present."""
    if jax.process_count() == 1:
        return np.asarray(a)[None]
    from jax.experimental import multihost_utils

    barrier("tdyn.gather")
    try:
        return np.asarray(multihost_utils.process_allgather(np.asarray(a)))
    except Exception as err:
        raise _lost("a gather", err) from None
