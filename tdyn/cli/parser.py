"""The argparse declarations of `tdyn` and its subcommands, with their examples (docs/model.md section 7)."""

from __future__ import annotations

import argparse
import re

from tdyn.cli import identification, simulation
from tdyn.cli.arguments import count, finite, natural, positive

EPILOG_SIMULATE = """\
examples:
  tdyn simulate data/ewh35/vehicle.toml --out out/straight
      60 s straight run on the file's hydrostatic drive, pedal 0.4 (about 1.6 m/s), from rest: the seed
      study's test procedure, 10 s at idle, then the pedal eased in over 40 s
  tdyn simulate data/ewh35/vehicle.toml --steady --set body.cog_x_m=0.84 --out out/lor37
      steady state with the CoG at x_g/L = 0.3 (LoR 3:7)
  tdyn simulate data/ewh35/vehicle.toml --drive torque --motor-torque-Nm 90 --duration-s 10 --out out/t
  tdyn simulate data/ewh35/vehicle.toml --drive hydrostatic --protocol working-cycle --stop-s 60 \
      --duration-s 70 --out out/cycle      the seed study's working cycle as its test vehicle ran it
  tdyn simulate data/ewh35/vehicle.toml --protocol working-cycle --direct-start --out out/direct
      the pedal stepped at the start signal (the seed study's simulation): the start-up torque spike
  tdyn simulate data/ewh35/vehicle.toml --drive hydrostatic --protocol heavy-load --duration-s 40 --out out/heavy
      grade steps that shift the motor to 80 mL/r and, with the pedal floored, open the relief valve
  tdyn simulate data/ewh35/vehicle.toml --backend mjx --road-amplitude-m 0.02 --duration-s 10 --out out/road
      the 3D model (MuJoCo MJX: roll, pitch, tire vertical dynamics) on a 2 cm uneven test road

outputs in DIR: timeseries.csv (one column per channel, units in the names), summary.json
(front_axle_torque_Nm, rear_axle_torque_Nm, vehicle_speed_mps, per-wheel slips, loads, torques) and
timeseries.png (and hydraulics.png for the hydrostatic drive: engine speed, displacements, pressure,
relief flow, motor torque and speed); with --steady: summary.json and steady.png.
"""


EPILOG_SYNTH = """\
examples:
  tdyn synth data/ewh35/vehicle.toml --truth data/ewh35/campaign/truth.toml --noise data/ewh35/campaign/noise.toml \
      --seed 1 --out out/campaign
  tdyn synth data/ewh35/vehicle.toml --truth data/ewh35/campaign/truth.toml --noise none --rate-hz 200 \
      --backend mjx --road-amplitude-m 0.02 --out out/clean3d
      noise-free, simulated by the 3D model on a 2 cm test road (for tdyn degrade; docs/model.md section 6.11)
"""


EPILOG_SWEEP = """\
examples:
  tdyn sweep data/ewh35/vehicle.toml --steady --grid body.cog_x_m=1.0:2.0:21 --out out/lor
      steady straight runs over 21 CoG positions (hydrostatic drive, pedal 0.4)
  tdyn sweep data/ewh35/vehicle.toml --steady --drive speed --grid body.cog_x_m=0.84:1.96:15 \
      --grid steer.mode=fws,4ws --grid steer.radius_m=4.7,6.6,8.8 --grad --out out/turns
      steady circles, CoG x steering mode x radius, with d(output)/d(field) columns
  tdyn sweep data/ewh35/vehicle.toml --drive speed --grid body.cog_y_m=-0.38:0.38:9 --distance-m 100 \
      --duration-s 75 --out out/drift     straight rollouts from rest: lateral drift over 100 m
  tdyn sweep data/ewh35/vehicle.toml --drive speed --protocol fws --grid steer.radius_m=4.7,6.6,8.8 \
      --grid driveline.axle_diff=nospin,locked --out out/fws     steering-cycle rollouts, two drivelines
  tdyn sweep data/ewh35/vehicle.toml --backend mjx --drive speed --grid scenario.grade_pct=0,5,10 \
      --duration-s 5 --out out/grade3d     3D rollouts (roll, pitch, tire springs) up three grades

grid fields: any scalar vehicle field by its dotted name (body.cog_x_m, tire.k_z_N_per_m, ground.K_m,
...; choices such as driveline.axle_diff=nospin,locked,open compile once each), and the scenario
fields steer.mode (fws,4ws), steer.radius_m (reference radius: rear-axle centre for FWS, mid-wheelbase
for 4WS), scenario.carrier_speed_rad_s (default 3), scenario.pedal (0.4), scenario.grade_pct (0),
scenario.motor_torque_Nm (0). FIELD=start:stop:n is n evenly spaced values, ends included; FIELD=v1,v2
a list; FIELD=v one value. Every value is checked against the field's range, and the vehicle at
every corner of the grid.

The points are evaluated in parts (--chunk points, a multiple of 8) by vmap, dealt over every device:
the CPU cores (exposed as JAX devices) or the GPUs; with --distributed over every process of a
jax.distributed job (docs/model.md section 7.1 has the launch recipes). Each part is written as
Parquet under DIR's working folder as it finishes, so memory stays flat in the number of points, and
a killed sweep rerun with --resume evaluates only the missing parts.

  tdyn sweep data/ewh35/vehicle.toml --steady --drive speed --grid body.cog_x_m=0.84:1.96:1000 \
      --grid ground.K_m=0.008:0.03:1000 --out out/big          10^6 points; after a kill: add --resume
  tdyn sweep ... --distributed --coordinator localhost:12355 --num-processes 2 --process-id 0 --out out/d
      (and --process-id 1 in a second shell): two processes on one machine

outputs in DIR: table.csv (one row per design point: the grid values, the outputs, with --grad the
d(output)/d(field) columns), table.parquet (the same), manifest.json, summary.json (grid, timing,
devices, output ranges, with --grad the fields ranked by how far they move each output over the
grid) and one figure per output (OUTPUT.png: lines, or a heatmap over two long numeric axes).
Exit status 1 when some points did not converge or came out non-finite (they stay in the table).
"""


EPILOG_FIT = """\
examples:
  tdyn fit data/ewh35/campaign --out results/
      the default free set on the shipped synthetic campaign (truth in data/ewh35/campaign/truth.toml)
  tdyn fit data/ewh35/campaign --free ground.K_m ground.f_r=0.01:0.04 --prior ground.f_r=0.02:0.005 --out out/fit2
      two free parameters, one with its own bounds and a Gaussian prior
  tdyn fit data/ewh35/campaign --multistart 16 --out out/ms     16 starts spread over the bounds
  tdyn fit data/paper2019 --out out/paper     the seed study's published numbers (steady targets)
  tdyn fit data/ewh35/campaign --out results/ --resume          continue a killed fit
  tdyn fit data/ewh35/campaign --multistart 16 --distributed --out out/ms   (every process): the starts
      spread over the processes of a jax.distributed job (docs/model.md section 6.9)
  tdyn fit fleet/truck1 fleet/truck2 fleet/truck3 --out out/fleet     one fit per dataset, out/fleet/truck1/
      ...; with --distributed the datasets are dealt over the processes

free parameters are dotted vehicle fields, NAME or NAME=LO:HI (default bounds: docs/model.md section 9).
The default free set is ground.K_m ground.phi_deg ground.f_r tire.k_z_N_per_m tire.eta_r
body.cog_x_m body.cog_y_m (on Bekker soil: ground.n ground.k_phi_N_per_m_n2 ground.c_Pa
ground.phi_deg ground.K_m). A parameter that ends at a bound is reported "at bound", without a
standard error (docs/model.md section 6.11).

sensor model (docs/model.md section 6.10): the front-axle torque log of run r is fitted as
gain * torque(t - delay) + offset_r + drift_r * t. Measured data (synthetic = false) get every term
(one delay for all runs), synthetic data their offsets; dataset.toml's [sensor] table or the flags
below change that. Logs of any rate, jittered or with gaps, are resampled onto a 10 ms grid
(dataset.toml's dt_s or --dt-s to change it).

adequacy (docs/model.md section 6.11): after the fit, per run the residual RMS against sigma_Nm, its
mean, a Ljung-Box whiteness test and the share of the residual a delay, gain or drift would explain;
"WARNING: the model does not explain the data" where a run's residual exceeds 2 sigma_Nm or has such
structure.

outputs in DIR: fit.json (estimates, standard errors, 95% intervals, sensor terms, adequacy,
correlations, identifiability, cost history, stop reason), fitted_vehicle.toml, traces.npz,
measured_vs_model.png, residuals.png, residual_spectrum.png, cost.png, correlation.png, and
checkpoint.json (written every iteration, for --resume).

compiles: the first fit compiles its programs (about 20 s on a 2-core CPU) and keeps them in
~/.cache/tdyn. The grid is padded to at most 1/8 more steps than the longest run and the runs to at
most 1/4 more (masked; docs/model.md section 6.2), so a later campaign of a similar size, with the
same vehicle kind, free set and sensor model, runs those programs without compiling.
"""


EPILOG_DEGRADE = """\
example:
  tdyn synth data/ewh35/vehicle.toml --truth data/ewh35/campaign/truth.toml --noise none --rate-hz 200 --out out/clean
  tdyn degrade out/clean --rate-hz 50 --delay-s 0.1 --gain 0.97 --seed 3 --out out/logger50
  tdyn check out/logger50 && tdyn fit out/logger50 --out out/fit50

The log of run r at the logger's time stamps t_i (jittered, rows dropped, an optional gap):
  gain * torque(t_i - delay) + offset_r + drift_r * t_i + road noise + white noise, clipped, quantised
(docs/model.md section 6.10). The folder's [sensor] table asks the fit for the whole sensor model;
[noise] records the settings and the drawn offsets and drifts, which tdyn report compares.
"""

EPILOG_DESIGN = """\
examples:
  tdyn design data/ewh35/campaign --fit results/ --candidates data/ewh35/candidates.toml --runs 3 --out out/design
      three more runs for the shipped campaign at its fitted values, D-optimal
  tdyn design data/ewh35/vehicle.toml --candidate "protocol=fws,4ws radius_m=4.7:10:5" \\
      --candidate "protocol=straight block_mass_kg=0,600 block_x_m=0.2:2.6:5" --runs 4 --samples 8 --out out/plan
      a programme from scratch, averaged over 8 draws from the bounds (Bayesian)
  tdyn design data/ewh35/campaign-sand --fit out/sand --criterion target --target ground.k_c_N_per_m_n1 \\
      --target ground.k_phi_N_per_m_n2 --candidates data/ewh35/candidates.toml --out out/lump
      runs that separate the parts of the soil lump k_c/b + k_phi

then: tdyn synth VEHICLE --truth T --programme DATASET/dataset.toml --programme out/design/dataset.toml --out out/more
outputs in DIR: design.json, design.csv (the ranked table), intervals.png (predicted 95 % interval widths
against the number of runs), dataset.toml (the proposed runs: tdyn synth --programme simulates it).
"""


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (docs/model.md section 8): `tdyn: error: ...`, exit status 2, the
    usage block left to --help; subcommands' parsers are of this class too."""

    def error(self, message: str):
        m = re.match(r"argument (\S+?)(?:/\S+)?: (.*)", message)
        if m and m.group(1) in m.group(2):  # our number types name the flag already
            message = m.group(2)
        self.exit(2, f"tdyn: error: {message} (see {self.prog} --help)\n")


def distributed_arguments(p: argparse.ArgumentParser) -> None:
    """--distributed and the coordinator's flags (tdyn.distributed; docs/model.md section 7.1)."""
    from tdyn import distributed

    p.add_argument("--distributed", action="store_true",
                   help="join a multi-process job on JAX's distributed runtime (SLURM, Open MPI and Kubernetes "
                        "launches are detected; or give the three flags below); every process runs this command")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="with --distributed: process 0's address")
    p.add_argument("--num-processes", type=count("--num-processes"), metavar="N", help="with --distributed: N processes")
    p.add_argument("--process-id", type=natural("--process-id"), metavar="I", help="with --distributed: this process, 0..N-1")
    p.add_argument("--heartbeat-s", type=count("--heartbeat-s"), default=distributed.HEARTBEAT_S, metavar="S",
                   help=f"with --distributed: a process silent this long is taken for dead (default {distributed.HEARTBEAT_S})")


def road_arguments(p: argparse.ArgumentParser) -> None:
    """--road-amplitude-m and --road-wavelength-m: the 3D backend's uneven test road (cli.arguments.model)."""
    p.add_argument("--road-amplitude-m", type=finite("--road-amplitude-m", 0.0, 0.2), default=0.0,
                   help="mjx: amplitude of the uneven test road (tdyn.mjx.terrain.uneven) [m] (default 0: flat)")
    p.add_argument("--road-wavelength-m", type=positive("--road-wavelength-m"), default=3.0,
                   help="mjx: wavelength of the uneven test road [m] (default 3)")


def degrade_arguments(sub) -> None:
    """`tdyn degrade`: its flags, one per field of identify.degrade.Logger."""
    from tdyn.identify.degrade import RANGES, Logger

    d = Logger()
    dg = sub.add_parser("degrade", help="degrade a clean synthetic campaign the way a field logger does",
                        description="Resample a clean campaign (tdyn synth, best at --noise none and a rate at least "
                                    "the log's) as a logger delivers it: its rate, clock jitter, dropped rows, a gap, "
                                    "delay, gain, zero offset and drift, road and white noise, clipping, quantisation.",
                        epilog=EPILOG_DEGRADE, formatter_class=argparse.RawDescriptionHelpFormatter)
    dg.add_argument("clean", help="the clean dataset folder")
    for name, unit, text in (("rate_Hz", "Hz", "log rate"), ("jitter_s", "s", "clock jitter (sd)"),
                             ("drop", "-", "fraction of rows lost"), ("gap_s", "s", "one gap per run (0: none)"),
                             ("delay_s", "s", "the log's lag behind the shaft"), ("gain", "-", "gauge gain"),
                             ("offset_Nm", "N m", "sd of the zero offset per run"),
                             ("drift_Nm_per_s", "N m/s", "sd of the zero drift per run"),
                             ("white_Nm", "N m", "white noise (sd)"), ("road_Nm", "N m", "road disturbance at top speed"),
                             ("quant_Nm", "N m", "quantisation step (0: none)"), ("clip_Nm", "N m", "range (0: none)")):
        dg.add_argument("--" + name.replace("_", "-").lower(), dest=name, type=finite("--" + name.replace("_", "-").lower(), *RANGES[name]),
                        default=getattr(d, name), help=f"{text} [{unit}] (default {getattr(d, name):g})")
    dg.add_argument("--road-band-hz", dest="road_band_Hz", nargs=2, type=finite("--road-band-hz", 0.0, 1e5),
                    default=list(d.road_band_Hz), metavar=("LO", "HI"), help="band of the road noise [Hz] (default 0.5 3)")
    dg.add_argument("--seed", type=natural("--seed"), default=0, help="random seed, an integer >= 0 (default 0)")
    dg.add_argument("--out", required=True, metavar="DIR", help="dataset folder to write (replaced atomically)")
    dg.set_defaults(func=identification.cmd_degrade)


def build_parser() -> argparse.ArgumentParser:
    from tdyn import backend, scenario, steering, study, sweep
    from tdyn.identify.optimize import OPTIMIZERS
    from tdyn.params import CHOICES

    drives = CHOICES[("driveline", "drive")]

    p = Parser(
        prog="tdyn",
        description="Differentiable drive-system dynamics of AWD machines without a centre differential.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="roll out (or solve the steady state of) one run",
                       description="Simulate one run of a vehicle: a rollout from rest, or the steady state.",
                       epilog=EPILOG_SIMULATE, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("vehicle", help="vehicle TOML file (schema: docs/model.md section 4)")
    s.add_argument("--protocol", choices=scenario.PROTOCOLS, default="straight",
                   help="test protocol (default straight); working-cycle and heavy-load need the hydrostatic drive; "
                        "fws and 4ws run the steering cycle (straight, steer in, circle, steer out, stop)")
    s.add_argument("--radius-m", type=positive("--radius-m"), help="fws/4ws: turning radius [m] (left turn)")
    s.add_argument("--radius-convention", choices=steering.CONVENTIONS, default="reference",
                   help="fws/4ws: --radius-m is that of the reference point (rear-axle centre for FWS, "
                        "mid-wheelbase for 4WS; default) or of the outer front wheel")
    s.add_argument("--distance-m", type=positive("--distance-m"),
                   help="straight: run until this distance is covered and report the lateral deviation of the "
                        "rear-axle centre over it (lateral_deviation_m)")
    s.add_argument("--drive", choices=drives,
                   help="drive source (default: the file's driveline.drive)")
    s.add_argument("--pedal", type=finite("--pedal", 0.0, 1.0), default=0.4,
                   help="walking pedal 0..1 for the hydrostatic drive (default 0.4)")
    s.add_argument("--motor-auto", action="store_true",
                   help="straight/--steady: let the hydrostatic motor shift with pressure (default: held at 80 mL/r)")
    s.add_argument("--idle-s", type=finite("--idle-s", 0.0, 1e4),
                   help="at rest with the engine idling and the drive engaged before the command ramps in [s] "
                        "(default 10 on the hydrostatic drive, the seed study's test procedure; 0 on the others)")
    s.add_argument("--direct-start", action="store_true",
                   help="the command stepped at the start signal, no idle phase and no ramp (the seed study's "
                        "simulation, with its start-up torque spike)")
    s.add_argument("--stop-s", type=finite("--stop-s", 0.0, 1e4),
                   help="working-cycle: time of the stop signal [s] (default: none)")
    s.add_argument("--carrier-speed-rad-s", type=finite("--carrier-speed-rad-s", 0.0, 50.0), default=3.0,
                   help="carrier (wheel) speed command for the speed drive [rad/s] (default 3.0)")
    s.add_argument("--motor-torque-Nm", type=finite("--motor-torque-Nm", -2000.0, 2000.0), default=0.0,
                   help="motor shaft torque for the torque drive [N m] (default 0)")
    s.add_argument("--grade-pct", type=finite("--grade-pct", -60.0, 60.0), default=0.0,
                   help="uphill road grade [%%] (default 0)")
    s.add_argument("--duration-s", type=positive("--duration-s"),
                   help="rollout length [s] (default 20, at least idle + ramp + 10; fws/4ws: the steering cycle's)")
    s.add_argument("--ramp-s", type=finite("--ramp-s", 0.0, 1e4),
                   help="the command (speed, torque or pedal) ramps in over this time, a smoothstep [s] "
                        "(default 40 on the hydrostatic drive, the driver easing the pedal in; otherwise 2 for "
                        "straight, 3 for fws/4ws)")
    s.add_argument("--dt-s", type=positive("--dt-s"), help="time step [s] (default: the file's sim.dt_s)")
    s.add_argument("--steady", action="store_true", help="solve the steady state instead of rolling out")
    s.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a vehicle field, e.g. --set body.cog_x_m=1.2 (repeatable)")
    s.add_argument("--backend", choices=backend.NAMES, default="planar",
                   help="planar: the planar model (default); mjx: the 3D model on MuJoCo MJX (roll, pitch, tire "
                        "vertical dynamics, grades as planes, uneven ground; rollouts from rest only; needs "
                        "pip install 'tdyn[mjx]')")
    road_arguments(s)
    s.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    s.set_defaults(func=simulation.cmd_simulate)

    st = sub.add_parser("study", help="reproduce a published study (paper2019: the seed study)",
                        description="Reproduce the seed study (docs/model.md section 1): LoR and LaR sweeps, FWS and 4WS "
                                    "circles at 8.8, 6.6, 4.7 m, the 600 kg block front and rear, each for the no-spin "
                                    "machine and for locked, open and open-centre drivelines; tables, figures and a "
                                    "report beside the published numbers.",
                        epilog="example:\n  tdyn study paper2019 --out out/paper2019", formatter_class=argparse.RawDescriptionHelpFormatter)
    st.add_argument("name", choices=study.STUDIES, help="the study")
    st.add_argument("--vehicle", default="data/ewh35/vehicle.toml", help="vehicle TOML (default data/ewh35/vehicle.toml)")
    st.add_argument("--data", default="data/paper2019", help="the published numbers (default data/paper2019)")
    st.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a vehicle field, e.g. --set ground.shear=janosi --set ground.K_m=0.015 "
                         "(the rigid-tread Janosi-Hanamoto tire of docs/model.md section 3.2.2, for comparison)")
    st.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    st.set_defaults(func=simulation.cmd_study)

    sw = sub.add_parser("sweep", help="evaluate a design grid (steady states or rollouts), with sensitivities",
                        description="Evaluate the Cartesian product of --grid axes over vehicle and scenario fields: "
                                    "steady states or rollouts from rest, vmapped in chunks and sharded over every "
                                    "device; one table row per design point, figures of the chosen outputs.",
                        epilog=EPILOG_SWEEP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("vehicle", help="vehicle TOML file (schema: docs/model.md section 4)")
    sw.add_argument("--grid", action="append", required=True, metavar="FIELD=start:stop:n|FIELD=v1,v2,...",
                    help="a grid axis (repeatable; the first axis varies slowest in the table)")
    sw.add_argument("--steady", action="store_true", help="solve steady states instead of rolling out")
    sw.add_argument("--protocol", choices=sweep.SWEEP_PROTOCOLS, default="straight",
                    help="straight (default), or turns of steer.radius_m with front-wheel or four-wheel steer "
                         "(rollouts: the steering cycle, values at the end of the circle)")
    sw.add_argument("--radius-convention", choices=steering.CONVENTIONS, default="reference",
                    help="steer.radius_m is that of the reference point (default) or of the outer front wheel")
    sw.add_argument("--duration-s", type=positive("--duration-s"), default=10.0,
                    help="straight rollouts: length [s] (default 10)")
    sw.add_argument("--distance-m", type=positive("--distance-m"),
                    help="straight rollouts: report lateral_deviation_m at this path length of the rear-axle "
                         "centre (default: at the end of the run)")
    sw.add_argument("--outputs", nargs="+", metavar="NAME",
                    help="scalar outputs (default front_axle_torque_Nm rear_axle_torque_Nm front_share "
                         "windup_power_W vehicle_speed_mps yaw_rate_rad_s; straight rollouts add "
                         "lateral_deviation_m path_m)")
    sw.add_argument("--grad", action="store_true",
                    help="add d(output)/d(field) columns for every numeric axis (forward mode; implicit "
                         "derivatives through steady states)")
    sw.add_argument("--chunk", type=count("--chunk"), metavar="N",
                    help="design points per device per compiled call (default 2048 steady, 256 rollouts; "
                         "rounded up to a multiple of 8); the table is the same on any number of devices")
    sw.add_argument("--drive", choices=drives,
                    help="drive source (default: the file's driveline.drive)")
    sw.add_argument("--backend", choices=backend.NAMES, default="planar",
                    help="planar model (default), or rollouts of the 3D model on flat ground (MuJoCo MJX; "
                         "pip install 'tdyn[mjx]'; about 10x slower per point, one long compile)")
    sw.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a vehicle field for every point, e.g. --set sim.dt_s=0.004 (repeatable)")
    sw.add_argument("--resume", action="store_true",
                    help="continue a killed sweep: keep the parts it wrote, evaluate the rest")
    distributed_arguments(sw)
    sw.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    sw.set_defaults(func=simulation.cmd_sweep)

    f = sub.add_parser("fit", help="identify parameters from a dataset of logs (or published steady numbers)",
                       description="Fit free vehicle parameters to every run of a dataset at once (Levenberg-Marquardt "
                                   "on forward-mode Jacobians), with standard errors, 95%% intervals, correlations and "
                                   "an identifiability report.",
                       epilog=EPILOG_FIT, formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("dataset", nargs="+", help="dataset folder (dataset.toml + one CSV per run; docs/model.md section 4); "
                   "several: a fleet, each fitted into DIR/NAME (NAME the folder's name)")
    f.add_argument("--free", nargs="+", metavar="FIELD[=LO:HI]", help="free parameters (replaces the default set)")
    f.add_argument("--prior", action="append", default=[], metavar="FIELD=MEAN:SD", help="Gaussian prior on a free field")
    f.add_argument("--multistart", type=count("--multistart"), default=1, metavar="N",
                   help="N starts: the vehicle file's values, then a Halton sample of the bounds (default 1)")
    f.add_argument("--optimizer", choices=OPTIMIZERS, default="lm", help="default lm (Levenberg-Marquardt)")
    f.add_argument("--max-iterations", type=count("--max-iterations"), default=100, metavar="N",
                   help="iteration budget (default 100)")
    sensor = f.add_argument_group(
        "sensor model of the front-axle torque log (docs/model.md section 6.10)",
        "log = gain * torque(t - delay) + offset + drift * t. Default: the dataset's [sensor] table, else all terms "
        "(delay shared) for measured data (synthetic = false), offsets only for synthetic data")
    sensor.add_argument("--offsets", action=argparse.BooleanOptionalAction, default=None,
                        help="a zero offset per run [N m]")
    sensor.add_argument("--drift", action=argparse.BooleanOptionalAction, default=None,
                        help="a linear zero drift per run [N m/s]")
    sensor.add_argument("--gain", action=argparse.BooleanOptionalAction, default=None,
                        help="one gain of the torque sensor [-]")
    sensor.add_argument("--delay", choices=("off", "shared", "run"), default=None,
                        help="the logger's time delay [s]: one for all runs (shared), one per run, or off")
    f.add_argument("--profile", action="store_true",
                   help="profile-likelihood 95%% intervals of the physical parameters beside the Wald ones (8 points "
                        "each, re-optimised: about 4 fit iterations per parameter; docs/model.md section 6.11)")
    f.add_argument("--huber", type=positive("--huber"), metavar="DELTA",
                   help="robust Huber loss with threshold DELTA (in units of sigma_Nm)")
    f.add_argument("--dt-s", type=positive("--dt-s"), help="simulation grid [s] (default: the dataset's dt_s, else 0.01 "
                   "for time series, whatever the log rate; docs/model.md section 6.10)")
    f.add_argument("--vehicle", help="vehicle TOML to start from (default: the one dataset.toml names)")
    f.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a vehicle field")
    f.add_argument("--backend", choices=backend.NAMES, default="planar",
                   help="model of the time-series runs: planar (default) or mjx, the 3D model (slower; needs "
                        "pip install 'tdyn[mjx]')")
    f.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.json")
    distributed_arguments(f)
    f.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    f.set_defaults(func=identification.cmd_fit)

    c = sub.add_parser("check", help="validate a dataset folder without fitting",
                       description="Read and validate a dataset (dataset.toml, every CSV, the vehicle) and list its runs; "
                                   "per log its rate, clock jitter, dropped rows, gaps, clipped samples and a first "
                                   "estimate of the sensor delay (against the model at the vehicle file's values; "
                                   "docs/model.md section 6.10).")
    c.add_argument("dataset", help="dataset folder")
    c.add_argument("--no-delay", action="store_true", help="skip the delay estimate (it rolls the model out once)")
    c.set_defaults(func=identification.cmd_check)

    sy = sub.add_parser("synth", help="simulate a synthetic test campaign with a known truth",
                        description="Simulate the seed study's test programme (straight, block rear, block front; FWS "
                                    "and 4WS at 8.8, 6.6, 4.7 m) with the truth laid over the vehicle, add the documented "
                                    "noise (identify/synth.py) and write a dataset folder labelled synthetic.",
                        epilog=EPILOG_SYNTH,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sy.add_argument("vehicle", help="vehicle TOML (the fit's starting values)")
    sy.add_argument("--truth", required=True, help="partial vehicle TOML: the true values")
    sy.add_argument("--noise", help="NOISE.toml (white_Nm, offset_Nm, road_Nm, road_band_Hz), or none "
                                    "(default: the documented default noise)")
    sy.add_argument("--seed", type=natural("--seed"), default=0, help="random seed, an integer >= 0 (default 0)")
    sy.add_argument("--rate-hz", type=positive("--rate-hz"), default=100.0, help="log rate = simulation grid (default 100)")
    sy.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a vehicle field")
    sy.add_argument("--programme", action="append", default=[], metavar="DATASET_TOML",
                    help="simulate the [[run]] tables of this dataset.toml (a dataset's, or the skeleton of tdyn design) "
                         "instead of the seed study's programme (repeatable: the runs of every file)")
    sy.add_argument("--backend", choices=backend.NAMES, default="planar",
                    help="the model that simulates the runs: planar (default) or mjx, the 3D model (roll, pitch, "
                         "tire vertical dynamics; on the uneven road of --road-amplitude-m; the seed programme, nine "
                         "64 s runs, takes about a minute at 200 Hz on two CPU cores; docs/model.md section 10)")
    road_arguments(sy)
    sy.add_argument("--record-command", action="store_true", help="write this command line into the provenance")
    sy.add_argument("--out", required=True, metavar="DIR", help="dataset folder to write (replaced atomically)")
    sy.set_defaults(func=identification.cmd_synth)

    degrade_arguments(sub)

    de = sub.add_parser("design", help="propose the test runs to drive next (experiment design)",
                        description="Rank candidate runs by the Fisher information of their predicted logs (the fit's "
                                    "forward-mode Jacobians) on top of the runs already driven; choose K runs greedily "
                                    "(D-, A-optimal or targeted), refine their continuous settings by gradient, write "
                                    "the table, a plot of predicted interval widths and a dataset.toml skeleton.",
                        epilog=EPILOG_DESIGN, formatter_class=argparse.RawDescriptionHelpFormatter)
    de.add_argument("source", metavar="DATASET|VEHICLE", help="dataset folder (its runs count as driven) or vehicle TOML")
    de.add_argument("--fit", metavar="DIR", help="a tdyn fit folder: its estimates, free set and gain")
    de.add_argument("--free", nargs="+", metavar="FIELD[=LO:HI]", help="free parameters (default: the fit's, else as fit)")
    de.add_argument("--prior", action="append", default=[], metavar="FIELD=MEAN:SD", help="Gaussian prior on a free field")
    de.add_argument("--candidates", metavar="FILE", help="TOML file of [[family]] tables (docs/model.md section 6.8)")
    de.add_argument("--candidate", action="append", default=[], metavar="SPEC",
                    help='a family on the command line, e.g. "protocol=fws,4ws radius_m=4.7:10:5" (repeatable)')
    de.add_argument("--runs", type=count("--runs"), default=3, metavar="K", help="runs to propose (default 3)")
    de.add_argument("--criterion", choices=("d", "a", "target"), default="d",
                    help="d: log det of the covariance (default); a: its trace (relative units); target: the "
                         "variance of the --target parameters or combinations")
    de.add_argument("--target", action="append", default=[], metavar="NAME|C*NAME+C*NAME",
                    help="a parameter or a linear combination for --criterion target (repeatable)")
    de.add_argument("--samples", type=natural("--samples"), default=0, metavar="N",
                    help="0: at the estimate (default); N: average the criterion over N draws from the priors, "
                         "else from the bounds (Bayesian design)")
    de.add_argument("--design-dt-s", type=positive("--design-dt-s"), default=0.05,
                    help="simulation grid of the candidates [s] (default 0.05; the information is scaled to the log rate)")
    de.add_argument("--refine-steps", type=natural("--refine-steps"), default=3, metavar="N",
                    help="gradient steps on the continuous settings of each proposed run (default 3; 0: none)")
    de.add_argument("--noise", help="NOISE.toml or none (default: the dataset's [noise], else white at sigma_Nm)")
    de.add_argument("--seed", type=natural("--seed"), default=0, help="seed of the prior draws (default 0)")
    de.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    de.set_defaults(func=identification.cmd_design)

    rp = sub.add_parser("report", help="print a fit's summary table and redraw its plots",
                        description="Read DIR/fit.json (and traces.npz) written by tdyn fit; print the summary table "
                                    "and redraw the plots.")
    rp.add_argument("dir", help="the --out folder of a fit")
    rp.set_defaults(func=identification.cmd_report)
    return p
