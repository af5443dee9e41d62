"""Memory of the longest gradients: reverse mode through a rollout, plain and in jax.checkpoint
segments, against forward mode, as the horizon and the batch grow (docs/model.md section 5, 6).

    python benchmarks/memory.py [--quick] [--horizons-s 1,2,4,8] [--batches 1,8,64] [--segment 50]

The loss is the sum of squares of the front-axle torque over a straight run of the reference vehicle
(data/ewh35/vehicle.toml) from rest, as a function of three parameters (ground.K_m,
tire.k_z_N_per_m, tire.eta_r); the batch rows vmap it over a sweep of body.cog_x_m. For every horizon (at batch 1) and every batch (a
vmapped sweep of cog_x over the longest horizon of --batches-horizon-s) three compiled programs:
  - reverse: jax.grad through `tdyn.rollout` (lax.scan stores every step's residuals);
  - reverse, checkpointed: the same through `rollout(..., checkpoint_steps=segment)`;
  - forward: jax.jacfwd (three tangents ride along the rollout; nothing is stored).
Memory is XLA's own account of the compiled program's temporary buffers
(`compiled.memory_analysis().temp_size_in_bytes`), so it does not depend on the machine's load;
run time is the fastest of three calls after the compile. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import datetime
import os
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import tdyn  # noqa: E402
from machine import ROOT, cpu_name, git_revision  # noqa: E402
from tdyn import scenario, simulate  # noqa: E402

FIELDS = ("ground.K_m", "tire.k_z_N_per_m", "tire.eta_r")


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="horizons 1,2 s and batches 1,8")
    ap.add_argument("--horizons-s", help="comma-separated horizons [s] at batch 1 (default 1,2,4,8)")
    ap.add_argument("--batches", help="comma-separated batch sizes (default 1,8,64)")
    ap.add_argument("--batches-horizon-s", type=float, default=2.0, help="horizon of the batch rows [s]")
    ap.add_argument("--segment", type=int, default=50, help="checkpoint segment [steps]")
    return ap.parse_args(argv)


def loss_fn(params, horizon_s: float, segment: int | None):
    dt = float(params.sim.dt_s)
    u = scenario.straight(horizon_s, dt, 3.0, ramp_s=min(2.0, horizon_s / 2))

    def loss(values, cog_x):
        p = params
        for name, v in zip(FIELDS, values):
            p = tdyn.set_field(p, name, v)
        p = tdyn.set_field(p, "body.cog_x_m", cog_x)
        s0 = tdyn.initial_state(p, jax.tree.map(lambda a: a[0], u))
        _, out = simulate._rollout(p, s0, u, segment)
        return jnp.sum(out["front_axle_torque_Nm"] ** 2)

    return loss, u.grade_rad.shape[0]


def measure(fn, *args) -> tuple[float, float, float]:
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    temp = compiled.memory_analysis().temp_size_in_bytes
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return temp, min(runs), compile_s


def rows(params, horizon_s: float, batch: int, segment: int):
    x0 = jnp.stack([tdyn.get_field(params, n) for n in FIELDS])
    cog = jnp.linspace(0.45, 0.55, batch) * float(params.body.wheelbase_m)
    out = []
    for mode, seg, transform in (("reverse", None, jax.grad), (f"reverse, checkpoint {segment}", segment, jax.grad),
                                 ("forward (jacfwd)", None, jax.jacfwd)):
        loss, n = loss_fn(params, horizon_s, seg)
        g = transform(loss)
        fn = (lambda x, c: g(x, c[0])) if batch == 1 else (lambda x, c: jax.vmap(g, in_axes=(None, 0))(x, c))
        temp, run_s, compile_s = measure(fn, x0, cog)
        out.append({"mode": mode, "steps": n, "batch": batch, "temp_MB": temp / 1e6, "run_s": run_s,
                    "compile_s": compile_s})
    return out


def main(argv=None):
    args = parse_args(argv)
    horizons = [float(h) for h in (args.horizons_s or ("1,2" if args.quick else "1,2,4,8")).split(",")]
    batches = [int(b) for b in (args.batches or ("1,8" if args.quick else "1,8,64")).split(",")]
    params = tdyn.load_vehicle(ROOT / "data/ewh35/vehicle.toml")
    table = [r for h in horizons for r in rows(params, h, 1, args.segment)]
    table += [r for b in batches if b > 1 for r in rows(params, args.batches_horizon_s, b, args.segment)]
    dev = jax.devices()[0]
    print(f"# Gradient memory through rollouts ({dev.platform}: {dev.device_kind if dev.platform != 'cpu' else cpu_name()}, "
          f"tdyn {git_revision()}, {datetime.date.today()}, load {os.getloadavg()[0]:.1f})\n")
    print("| mode | steps | batch | temporaries [MB] | per step [kB] | run [s] | compile [s] |")
    print("|---|---|---|---|---|---|---|")
    for r in table:
        per = 1e3 * r["temp_MB"] / (r["steps"] * r["batch"])
        print(f"| {r['mode']} | {r['steps']} | {r['batch']} | {r['temp_MB']:.2f} | {per:.2f} | {r['run_s']:.3f} | "
              f"{r['compile_s']:.1f} |")
    by = {(r["mode"], r["steps"], r["batch"]): r for r in table}
    longest = max(r["steps"] for r in table if r["batch"] == 1)
    plain = by[("reverse", longest, 1)]
    ckpt = by[(f"reverse, checkpoint {args.segment}", longest, 1)]
    print(f"\nAt {longest} steps the checkpointed gradient needs {ckpt['temp_MB'] / plain['temp_MB']:.2f}x the memory of "
          f"the plain one, in {ckpt['run_s'] / plain['run_s']:.2f}x the time.")


if __name__ == "__main__":
    main()
