"""The bad-input corpus (docs/model.md section 8) as data: one Case per bad input, over every command.

A case runs in a fresh folder holding a copy of data/ and of tests/data/good_tiny as tiny/ (its vehicle
data/ewh35/vehicle.toml), after `files` are made there: {path: text or bytes, DIR (a folder),
Link(target) (a symlink), Mode(text, mode) (chmod; a folder when text is None), LOCKED (a lock held by
another job)}. The command
must refuse with exit status 2, one line on stderr holding every word of `words`, no traceback, nothing
on stdout, and leave the folder as it was (tests/test_bad_inputs.py).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GOOD = ROOT / "tests" / "data" / "good_tiny"
V = "data/ewh35/vehicle.toml"
DS = "data/ewh35/campaign"
DIR = object()  # make a folder
LOCKED = object()  # hold this lock file, as another tdyn job would


@dataclass(frozen=True)
class Link:
    target: str


@dataclass(frozen=True)
class Mode:
    text: str | None
    mode: int


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple
    words: tuple
    files: dict = field(default_factory=dict)


VEHICLE = (ROOT / V).read_text()
TINY_TOML = (GOOD / "dataset.toml").read_text().replace("../../../data/", "../data/")
STRAIGHT = (GOOD / "straight.csv").read_text()
BIG = "9" * 400  # fits no float
HUGE = "9" * 5000  # more digits than Python converts
DEEP = "[" * 5000 + "]" * 5000
TRUTH = "[ground]\nK_m = 0.018\n"
NOISE = "white_Nm = 20.0\n"


def vehicle(old: str, new: str) -> str:
    """The reference vehicle file with one substitution."""
    assert old in VEHICLE, old
    return VEHICLE.replace(old, new, 1)


def tiny(old: str, new: str) -> str:
    """tiny/dataset.toml with one substitution."""
    assert old in TINY_TOML, old
    return TINY_TOML.replace(old, new, 1)


def straight(text: str) -> dict:
    """tiny/ with straight.csv replaced."""
    return {"tiny/straight.csv": text}


def sim(*argv: str) -> tuple:
    return ("simulate", *argv)


FIT_OK = {"parameters": {"ground.K_m": {"estimate": 0.018, "stderr": 1e-4, "ci95": [0.0178, 0.0182]}}, "cost": 1.0,
          "iterations": 3, "stop_reason": "step", "multistart": {"starts": 1, "same_optimum": 1}, "n_data": 10, "dof": 9,
          "residual_scale": 1.0, "sigma_Nm": 10.0, "covariance_method": "iid",
          "identifiability": {"directions": [], "poorly_determined": [], "notes": []}, "cost_history": [2.0, 1.0],
          "optimizer": "lm", "correlation": {"names": ["ground.K_m"], "matrix": [[1.0]]},
          "nuisance": {"offset[a]": {"estimate": -3.0, "stderr": 0.5, "truth": -2.8}, "delay": {"estimate": 0.06, "stderr": None}},
          "adequacy": {"runs": {"a": {"rms_over_sigma": 1.1, "white": True}}, "warning": None},
          "profile": {"ground.K_m": {"ci95": [0.0177, 0.0183], "open": [False, True], "kappa": 1.02}}}


def fit_json(**changes) -> str:
    return json.dumps({**FIT_OK, **changes})


def traces(**changes) -> bytes:
    """traces.npz of one channel, two runs, three steps, with arrays changed (None: left out)."""
    arrays = {"t": np.arange(3.0), "measured": np.zeros((1, 2, 3)), "model": np.zeros((1, 2, 3)),
              "mask": np.ones((1, 2, 3)), "labels": np.array(["a", "b"]), "targets": np.array(["front_axle_torque_Nm"])}
    arrays.update(changes)
    buf = io.BytesIO()
    np.savez(buf, **{k: v for k, v in arrays.items() if v is not None})
    return buf.getvalue()


def _c(id, argv, words, files=None):
    return Case(id, tuple(argv), tuple(words) if isinstance(words, (tuple, list)) else (words,), files or {})


SIMULATE = [
    _c("missing vehicle", sim("nope.toml", "--out", "o"), ["nope.toml", "no such file"]),
    _c("vehicle is a folder", sim("v.toml", "--out", "o"), ["v.toml", "is a folder"], {"v.toml": DIR}),
    _c("vehicle is binary", sim("v.toml", "--out", "o"), ["v.toml", "binary"], {"v.toml": bytes(range(256))}),
    _c("vehicle is UTF-16", sim("v.toml", "--out", "o"), ["UTF-16"], {"v.toml": VEHICLE.encode("utf-16")}),
    _c("vehicle is latin-1", sim("v.toml", "--out", "o"), ["not UTF-8", "0xe9"], {"v.toml": VEHICLE.encode() + b"# caf\xe9\n"}),
    _c("vehicle is empty", sim("v.toml", "--out", "o"), ["missing section [body]"], {"v.toml": ""}),
    _c("vehicle malformed", sim("v.toml", "--out", "o"), ["malformed TOML", "line 1"], {"v.toml": "[body\n"}),
    _c("vehicle device", sim("/dev/null", "--out", "o"), ["/dev/null", "not a regular file"]),
    _c("unreadable vehicle", sim("v.toml", "--out", "o"), ["v.toml", "cannot read", "ermission"],
       {"v.toml": Mode(VEHICLE, 0)}),
    _c("400-digit mass", sim("v.toml", "--out", "o"), ["v.toml", "body.mass_kg", "does not fit a float", "(100, 100000] kg"],
       {"v.toml": vehicle("mass_kg = 15900.0", f"mass_kg = {BIG}")}),
    _c("5000-digit mass", sim("v.toml", "--out", "o"), ["malformed TOML", "4300 digits"],
       {"v.toml": vehicle("mass_kg = 15900.0", f"mass_kg = {HUGE}")}),
    _c("deep nesting", sim("v.toml", "--out", "o"), ["nested too deeply"], {"v.toml": f"x = {DEEP}\n"}),
    _c("nan cog", sim("v.toml", "--out", "o"), ["body.cog_x_m", "not finite"], {"v.toml": vehicle("cog_x_m = 1.512", "cog_x_m = nan")}),
    _c("inf mass", sim("v.toml", "--out", "o"), ["body.mass_kg", "not finite"], {"v.toml": vehicle("mass_kg = 15900.0", "mass_kg = inf")}),
    _c("string mass", sim("v.toml", "--out", "o"), ["body.mass_kg", "not a number"],
       {"v.toml": vehicle("mass_kg = 15900.0", 'mass_kg = "heavy"')}),
    _c("bool mass", sim("v.toml", "--out", "o"), ["body.mass_kg", "not a number"], {"v.toml": vehicle("mass_kg = 15900.0", "mass_kg = true")}),
    _c("array mass", sim("v.toml", "--out", "o"), ["body.mass_kg", "not a number"], {"v.toml": vehicle("mass_kg = 15900.0", "mass_kg = [1, 2]")}),
    _c("unknown section", sim("v.toml", "--out", "o"), ["unknown section [bodyy]"], {"v.toml": VEHICLE + "\n[bodyy]\nx = 1\n"}),
    _c("unknown field", sim("v.toml", "--out", "o"), ["unknown field body.masss_kg"], {"v.toml": vehicle("mass_kg", "masss_kg")}),
    _c("mass in tonnes", sim("v.toml", "--out", "o"), ["body.mass_kg = 15.9", "outside the valid range"],
       {"v.toml": vehicle("mass_kg = 15900.0", "mass_kg = 15.9")}),
    _c("cog off the wheelbase", sim("v.toml", "--out", "o"), ["body.cog_x_m = 3", "wheelbase"], {"v.toml": vehicle("cog_x_m = 1.512", "cog_x_m = 3.0")}),
    _c("unknown choice", sim("v.toml", "--out", "o"), ["driveline.axle_diff", "not one of"],
       {"v.toml": vehicle('axle_diff = "nospin"', 'axle_diff = "spool"')}),
    _c("number for a choice", sim("v.toml", "--out", "o"), ["driveline.drive = 3", "not one of"],
       {"v.toml": vehicle('drive = "hydrostatic"', "drive = 3")}),
    _c("added mass as a table", sim("v.toml", "--out", "o"), ["added_mass", "array of tables"],
       {"v.toml": VEHICLE + "\n[body.added_mass]\nmass_kg = 600.0\n"}),
    _c("400-digit added mass", sim("v.toml", "--out", "o"), ["added_mass[0].mass_kg", "does not fit a float"],
       {"v.toml": VEHICLE + f"\n[[body.added_mass]]\nmass_kg = {BIG}\nx_m = 1.0\n"}),
    _c("duplicate key", sim("v.toml", "--out", "o"), ["malformed TOML"], {"v.toml": vehicle("mass_kg = 15900.0", "mass_kg = 1.0\nmass_kg = 2.0")}),
    _c("body not a table", sim("v.toml", "--out", "o"), ["[body] must be a table"], {"v.toml": "body = 5\n"}),
    _c("BOM and a real error", sim("v.toml", "--out", "o"), ["body.mass_kg = 15.9", "outside the valid range"],
       {"v.toml": b"\xef\xbb\xbf" + vehicle("mass_kg = 15900.0", "mass_kg = 15.9").encode()}),
    _c("--set 400 digits", sim(V, "--set", f"body.mass_kg={BIG}", "--out", "o"), ["body.mass_kg", "does not fit a float"]),
    _c("--set 5000 digits", sim(V, "--set", f"body.mass_kg={HUGE}", "--out", "o"), ["body.mass_kg", "not a number", "5000 characters"]),
    _c("--set without =", sim(V, "--set", "nope", "--out", "o"), ["--set", "section.field=value"]),
    _c("--set text", sim(V, "--set", "body.cog_x_m=abc", "--out", "o"), ["body.cog_x_m", "not a number"]),
    _c("--set three parts", sim(V, "--set", "a.b.c=1", "--out", "o"), ["--set", "expected section.field"]),
    _c("--set unknown section", sim(V, "--set", "nope.x=1", "--out", "o"), ["--set", "unknown section"]),
    _c("--set array", sim(V, "--set", "body.cog_x_m=[1, 2]", "--out", "o"), ["body.cog_x_m", "not a number"]),
    _c("--set two values", sim(V, "--set", "body.cog_x_m=1\nbody.mass_kg = 2", "--out", "o"), ["--set", "expected one value"]),
    _c("--set dt, one step", sim(V, "--set", "sim.dt_s=0.05", "--duration-s", "0.06", "--out", "o"), ["--duration-s", "two time steps"]),
    _c("--duration-s 1e-6", sim(V, "--duration-s", "1e-6", "--out", "o"), ["--duration-s", "two time steps of 0.002 s"]),
    _c("--duration-s 1e9", sim(V, "--duration-s", "1e9", "--out", "o"), ["--duration-s", "5e+11 time steps", "would need", "the limit is 8 GiB"]),
    _c("--duration-s nan", sim(V, "--duration-s", "nan", "--out", "o"), ["--duration-s", "finite number > 0"]),
    _c("--duration-s negative", sim(V, "--duration-s", "-1", "--out", "o"), ["--duration-s", "> 0"]),
    _c("--pedal 3", sim(V, "--pedal", "3", "--out", "o"), ["--pedal = 3", "[0, 1]"]),
    _c("--pedal text", sim(V, "--pedal", "half", "--out", "o"), ["--pedal must be a number", "'half'"]),
    _c("unknown protocol", sim(V, "--protocol", "slalom", "--out", "o"), ["--protocol", "invalid choice"]),
    _c("radius on a straight", sim(V, "--radius-m", "5", "--out", "o"), ["--radius-m", "applies to protocol fws or 4ws"]),
    _c("fws without radius", sim(V, "--protocol", "fws", "--out", "o"), ["--radius-m", "is needed by protocol fws"]),
    _c("turn too tight", sim(V, "--protocol", "fws", "--radius-m", "1", "--out", "o"), ["--radius-m 1"]),
    _c("working cycle on the speed drive", sim(V, "--protocol", "working-cycle", "--drive", "speed", "--out", "o"),
       ["--protocol", "needs the hydrostatic drive"]),
    _c("steady working cycle", sim(V, "--protocol", "working-cycle", "--steady", "--out", "o"), ["--steady", "varies in time"]),
    _c("unknown option", sim(V, "--bogus", "--out", "o"), ["unrecognized arguments: --bogus"]),
    _c("no --out", sim(V), ["required", "--out"]),
    _c("no command", (), ["required", "COMMAND"]),
]

OUT = [
    _c("--out is a file", sim(V, "--out", "o"), ["--out o", "is a file, not a folder"], {"o": "x"}),
    _c("--out under a file", sim(V, "--out", "f/o"), ["--out f/o", "is a file, not a folder"], {"f": "x"}),
    _c("--out with foreign files", sim(V, "--out", "data"), ["--out data", "which tdyn simulate does not write"]),
    _c("--out with a foreign file", sim(V, "--out", "o"), ["notes.txt"], {"o/summary.json": "{}", "o/notes.txt": "mine"}),
    _c("--out .", sim(V, "--out", "."), ["--out .", "current folder"]),
    _c("--out a symlink", sim(V, "--out", "o"), ["--out o", "symlink"], {"o": Link("data")}),
    _c("--out locked", sim(V, "--out", "o"), ["--out o", "another tdyn job (pid"], {".o.lock": LOCKED}),
    _c("--out cannot be made", sim(V, "--out", "/proc/tdyn/o"), ["--out /proc/tdyn/o", "cannot"]),
    _c("--out in a read-only folder", sim(V, "--out", "ro/o"), ["--out ro/o", "cannot write in"], {"ro": Mode(None, 0o555)}),
]

SWEEP = [
    _c("grid without =", ("sweep", V, "--grid", "body.cog_x_m", "--out", "o"), ["--grid", "expected FIELD=start:stop:n"]),
    _c("grid unknown field", ("sweep", V, "--grid", "body.nope=1,2", "--out", "o"), ["--grid body.nope", "unknown field"]),
    _c("grid n = 0", ("sweep", V, "--grid", "body.cog_x_m=1:2:0", "--out", "o"), ["--grid", "n = 0"]),
    _c("grid of 1e12 values", ("sweep", V, "--grid", "body.cog_x_m=1:2:1000000000000", "--out", "o"),
       ["--grid body.cog_x_m", "1e+12 values", "would need", "the limit is"]),
    _c("grid of 1e10 points", ("sweep", V, "--grid", "body.cog_x_m=1:2:100000", "--grid", "body.cog_y_m=-0.1:0.1:100000",
                                "--out", "o"), ["--grid", "1e+10 design points", "would need"]),
    _c("grid 5000-digit n", ("sweep", V, "--grid", f"body.cog_x_m=1:2:{HUGE}", "--out", "o"), ["--grid", "start:stop:n"]),
    _c("grid text values", ("sweep", V, "--grid", "body.cog_x_m=a,b", "--out", "o"), ["--grid", "must be numbers"]),
    _c("grid nan", ("sweep", V, "--grid", "body.cog_x_m=nan", "--out", "o"), ["--grid", "not a finite number"]),
    _c("grid off the wheelbase", ("sweep", V, "--grid", "body.cog_x_m=1,5", "--out", "o"), ["--grid", "body.cog_x_m = 5"]),
    _c("grid mode", ("sweep", V, "--steady", "--grid", "steer.mode=fws,zz", "--grid", "steer.radius_m=5", "--out", "o"),
       ["--grid", "steer.mode=zz", "not one of"]),
    _c("grid repeated", ("sweep", V, "--grid", "body.cog_x_m=1,1", "--out", "o"), ["--grid", "repeated values"]),
    _c("grid twice", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--grid", "body.cog_x_m=1.5", "--out", "o"), ["--grid", "given twice"]),
    _c("radius without mode", ("sweep", V, "--steady", "--grid", "steer.radius_m=5", "--out", "o"), ["--grid", "steer.mode"]),
    _c("sweep --duration-s 1e9", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--duration-s", "1e9", "--out", "o"),
       ["--duration-s", "would need"]),
    _c("sweep --duration-s 1e-6", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--duration-s", "1e-6", "--out", "o"),
       ["--duration-s", "two time steps"]),
    _c("sweep --chunk 0", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--chunk", "0", "--out", "o"), ["--chunk", ">= 1"]),
    _c("sweep dt axis", ("sweep", V, "--grid", "sim.dt_s=0.001,0.002", "--out", "o"), ["--grid", "sim.dt_s"]),
    _c("sweep --out a file", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--out", "o"), ["--out o", "is a file"], {"o": "x"}),
    _c("sweep --set 400 digits", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--set", f"tire.eta_r={BIG}", "--out", "o"),
       ["tire.eta_r", "does not fit a float"]),
    _c("sweep unknown output", ("sweep", V, "--steady", "--grid", "body.cog_x_m=1,2", "--outputs", "nope", "--out", "o"),
       ["--outputs nope", "not a scalar output"]),
    _c("sweep steady on mjx", ("sweep", V, "--steady", "--backend", "mjx", "--grid", "body.cog_x_m=1,2", "--out", "o"),
       ["--steady", "mjx"]),
    _c("sweep vehicle binary", ("sweep", "v.toml", "--grid", "body.cog_x_m=1,2", "--out", "o"), ["binary"],
       {"v.toml": b"\x00\x01"}),
    _c("sweep --coordinator alone", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--coordinator", "localhost:1", "--out", "o"),
       ["--coordinator", "needs --distributed"]),
    _c("sweep --num-processes 0", ("sweep", V, "--grid", "body.cog_x_m=1,2", "--distributed", "--num-processes", "0",
                                   "--out", "o"), ["--num-processes", ">= 1"]),
    _c("sweep --resume of another sweep", ("sweep", V, "--steady", "--grid", "body.cog_x_m=1,2", "--resume", "--out", "o"),
       ["--resume", "different sweep"], {".o.partial/manifest.json": '{"fingerprint": "0000"}'}),
]

P2 = "p2"  # a copy of data/paper2019 made by a case's files
PAPER = {f"{P2}/{p.name}": p.read_text().replace('"../ewh35/', '"../data/ewh35/') for p in (ROOT / "data/paper2019").iterdir()}


def paper(name: str, old: str, new: str) -> dict:
    """p2/ = data/paper2019 with one substitution in one file."""
    text = PAPER[f"{P2}/{name}"]
    assert old in text, old
    return {**PAPER, f"{P2}/{name}": text.replace(old, new, 1)}


def study(*argv: str) -> tuple:
    return ("study", "paper2019", *argv)


STUDY = [
    _c("study without data", study("--data", "nope", "--out", "o"), ["nope", "no dataset.toml"]),
    _c("study data lacks a point", study("--data", P2, "--out", "o"), ["block.csv", "the study needs", "block front"],
       paper("block.csv", "block front,600.0,0.2,0.0,1.2,1300.0\n", "")),
    _c("study LoR label", study("--data", P2, "--out", "o"), ["lor_sweep.csv", "'LoR 3-7'"], paper("lor_sweep.csv", "LoR 3:7", "LoR 3-7")),
    _c("study findings malformed", study("--data", P2, "--out", "o"), ["findings.toml", "[[finding]]"],
       paper("findings.toml", 'id = "lar-drift"', "id = 5")),
    _c("study findings missing", study("--data", P2, "--out", "o"), ["findings.toml", "no such file"],
       {k: v for k, v in PAPER.items() if not k.endswith("findings.toml")}),
    _c("study published 400 digits", study("--data", P2, "--out", "o"), ["dataset.toml", "carrier_speed_rad_s", "does not fit"],
       paper("dataset.toml", "carrier_speed_rad_s = 3.0", f"carrier_speed_rad_s = {BIG}")),
    _c("study bad vehicle", study("--vehicle", "v.toml", "--out", "o"), ["v.toml", "malformed TOML"], {"v.toml": "[x"}),
    _c("study bad --set", study("--set", "tire.eta_r=9", "--out", "o"), ["tire.eta_r = 9", "outside the valid range"]),
    _c("unknown study", ("study", "paper2020", "--out", "o"), ["invalid choice: 'paper2020'"]),
    _c("study --out a file", study("--out", "o"), ["--out o", "is a file"], {"o": "x"}),
]


def synth(*argv: str, truth: str = "t.toml") -> tuple:
    return ("synth", V, "--truth", truth, *argv)


SYNTH = [
    _c("truth missing", synth("--out", "o", truth="nope.toml"), ["nope.toml", "no such file"]),
    _c("truth 400 digits", synth("--out", "o"), ["t.toml", "ground.K_m", "does not fit a float"], {"t.toml": f"[ground]\nK_m = {BIG}\n"}),
    _c("truth unknown field", synth("--out", "o"), ["t.toml", "unknown field ground.K"], {"t.toml": "[ground]\nK = 0.02\n"}),
    _c("truth out of range", synth("--out", "o"), ["t.toml", "ground.K_m = 5", "outside the valid range"], {"t.toml": "[ground]\nK_m = 5.0\n"}),
    _c("truth not a table", synth("--out", "o"), ["t.toml", "[ground] must be a table"], {"t.toml": "ground = 1\n"}),
    _c("truth is a folder", synth("--out", "o"), ["t.toml", "is a folder"], {"t.toml": DIR}),
    _c("noise binary", synth("--noise", "n.toml", "--out", "o"), ["n.toml", "binary"], {"t.toml": TRUTH, "n.toml": bytes(range(256))}),
    _c("noise latin-1", synth("--noise", "n.toml", "--out", "o"), ["n.toml", "not UTF-8"], {"t.toml": TRUTH, "n.toml": b"white_Nm = 1 # \xff\n"}),
    _c("noise folder", synth("--noise", "n.toml", "--out", "o"), ["n.toml", "is a folder"], {"t.toml": TRUTH, "n.toml": DIR}),
    _c("noise missing", synth("--noise", "n.toml", "--out", "o"), ["--noise", "n.toml", "no such file"], {"t.toml": TRUTH}),
    _c("noise UTF-16", synth("--noise", "n.toml", "--out", "o"), ["n.toml", "UTF-16"], {"t.toml": TRUTH, "n.toml": NOISE.encode("utf-16")}),
    _c("noise unknown field", synth("--noise", "n.toml", "--out", "o"), ["unknown noise field 'white'"],
       {"t.toml": TRUTH, "n.toml": "white = 1.0\n"}),
    _c("noise band", synth("--noise", "n.toml", "--out", "o"), ["road_band_Hz"], {"t.toml": TRUTH, "n.toml": "road_band_Hz = [3.0, 1.0]\n"}),
    _c("synth road negative", synth("--backend", "mjx", "--road-amplitude-m", "-0.01", "--out", "o"),
       ["--road-amplitude-m", "-0.01", "valid range"], {"t.toml": TRUTH}),
    _c("synth road on planar", synth("--road-amplitude-m", "0.02", "--out", "o"), ["--road-amplitude-m", "mjx", "planar"],
       {"t.toml": TRUTH}),
    _c("noise 400 digits", synth("--noise", "n.toml", "--out", "o"), ["white_Nm", "(400 digits)", "valid range"],
       {"t.toml": TRUTH, "n.toml": f"white_Nm = {BIG}\n"}),
    _c("--rate-hz 1e9", synth("--rate-hz", "1e9", "--out", "o"), ["--rate-hz", "sim.dt_s"], {"t.toml": TRUTH}),
    _c("--rate-hz 1e5", synth("--rate-hz", "100000", "--out", "o"), ["--rate-hz", "would need", "the limit is 8 GiB"], {"t.toml": TRUTH}),
    _c("--seed -1", synth("--seed", "-1", "--out", "o"), ["--seed", ">= 0"], {"t.toml": TRUTH}),
    _c("synth --out with foreign files", synth("--out", "data/ewh35"), ["--out data/ewh35", "which tdyn synth does not write"],
       {"t.toml": TRUTH}),
]


def check(folder: str = "tiny") -> tuple:
    return ("check", folder)


CHECK = [
    _c("no dataset folder", check("nope"), ["nope", "no such dataset folder"]),
    _c("dataset is a file", check("f"), ["f", "is not a folder"], {"f": "x"}),
    _c("dataset.toml is a folder", check("d"), ["dataset.toml", "is a folder"], {"d/dataset.toml": DIR}),
    _c("dataset.toml binary", check(), ["dataset.toml", "binary"], {"tiny/dataset.toml": b"\x00" * 8}),
    _c("dataset.toml deep", check(), ["dataset.toml", "nested too deeply"], {"tiny/dataset.toml": f"x = {DEEP}\n"}),
    _c("sigma 400 digits", check(), ["sigma_Nm", "does not fit a float"], {"tiny/dataset.toml": tiny("sigma_Nm = 20.0", f"sigma_Nm = {BIG}")}),
    _c("radius 400 digits", check(), ["radius_m", "does not fit a float"], {"tiny/dataset.toml": tiny("radius_m = 6.6", f"radius_m = {BIG}")}),
    _c("run set 400 digits", check(), ["body.cog_x_m", "does not fit a float"],
       {"tiny/dataset.toml": TINY_TOML + f"[run.set]\n\"body.cog_x_m\" = {BIG}\n"}),
    _c("run file passwd", check(), ["file = '../../../../../../etc/passwd'", "inside the folder"],
       {"tiny/dataset.toml": tiny('file = "straight.csv"', 'file = "../../../../../../etc/passwd"')}),
    _c("run file absolute", check(), ["must be a path inside the folder"],
       {"tiny/dataset.toml": tiny('file = "straight.csv"', f'file = "{GOOD / "straight.csv"}"')}),
    _c("run file symlink out", check(), ["file = 'link.csv'", "leads outside"],
       {"outside.csv": STRAIGHT, "tiny/link.csv": Link("../outside.csv"),
        "tiny/dataset.toml": tiny('file = "straight.csv"', 'file = "link.csv"')}),
    _c("run file not a string", check(), ["file must be a non-empty string"], {"tiny/dataset.toml": tiny('file = "straight.csv"', "file = 5")}),
    _c("run file is a folder", check(), ["straight.csv", "is a folder"], {"tiny/straight.csv": DIR}),
    _c("truth outside", check(), ["truth = '../t.toml'", "inside the folder"], {"t.toml": TRUTH, "tiny/dataset.toml": 'truth = "../t.toml"\n' + TINY_TOML}),
    _c("dataset truth unknown field", check(), ["truth.toml", "unknown field ground.K"],
       {"tiny/truth.toml": "[ground]\nK = 1.0\n", "tiny/dataset.toml": 'truth = "truth.toml"\n' + TINY_TOML}),
    _c("noise not a table", check(), ["noise must be a table"], {"tiny/dataset.toml": "noise = 5\n" + TINY_TOML}),
    _c("dataset vehicle is a folder", check(), ["vehicle = '../data'", "is a folder"], {"tiny/dataset.toml": tiny('"../data/ewh35/vehicle.toml"', '"../data"')}),
    _c("no runs", check(), ["no runs"], {"tiny/dataset.toml": 'name = "x"\nvehicle = "../data/ewh35/vehicle.toml"\nrun = 5\n'}),
    _c("csv semicolons", check(), ["straight.csv", "separated by semicolons"], straight(STRAIGHT.replace(",", ";"))),
    _c("csv tabs", check(), ["straight.csv", "separated by tabs"], straight(STRAIGHT.replace(",", "\t"))),
    _c("csv decimal commas", check(), ["straight.csv", "line 2 has 6 fields", "decimal commas"],
       straight(STRAIGHT.replace(".", ",").replace("time_s,front", "time_s,front"))),
    _c("csv NUL", check(), ["straight.csv", "binary", "NUL"], straight(STRAIGHT.replace("130.5244", "13\x000.5244"))),
    _c("csv UTF-16", check(), ["straight.csv", "UTF-16"], {"tiny/straight.csv": STRAIGHT.encode("utf-16")}),
    _c("csv latin-1", check(), ["straight.csv", "not UTF-8"], {"tiny/straight.csv": STRAIGHT.encode() + b"# \xe9\n"}),
    _c("csv empty", check(), ["straight.csv", "empty file"], straight("")),
    _c("csv header only", check(), ["straight.csv", "no data rows"], straight("time_s,front_axle_torque_Nm\n")),
    _c("csv huge field", check(), ["straight.csv", "malformed CSV", "field larger"], straight(STRAIGHT + "1," + "9" * 200000 + ",0\n")),
    _c("csv 1e400", check(), ["straight.csv", "NaN and inf"], straight(STRAIGHT.replace("130.5244", "1e400"))),
    _c("csv BOM and duplicate column", check(), ["column 'time_s' appears twice"],
       {"tiny/straight.csv": b"\xef\xbb\xbf" + STRAIGHT.replace("vehicle_speed_mps", "time_s").encode()}),
    _c("csv unit hint", check(), ["missing column 'front_axle_torque_Nm'", "front_axle_torque_kNm"],
       straight(STRAIGHT.replace("front_axle_torque_Nm", "front_axle_torque_kNm"))),
    _c("steady unknown condition", check(P2), ["lor_sweep.csv", "body.cog_z_m"], paper("lor_sweep.csv", "body.cog_x_m", "body.cog_z_m")),
    _c("steady condition out of range", check(P2), ["lor_sweep.csv", "'body.cog_x_m', line 2", "outside the valid range"],
       paper("lor_sweep.csv", "0.84", "84.0")),
    _c("steady without a target", check(P2), ["block.csv", "needs a target column"],
       paper("block.csv", "front_axle_torque_Nm", "front_torque")),
    _c("steady misnamed column", check(P2), ["block.csv", "column 'added_kg'", "unknown vehicle field"],
       paper("block.csv", "added_mass_kg", "added_kg")),
    _c("steady and time series mixed", check(P2), ["mixes steady and time-series runs"],
       {**paper("dataset.toml", 'file = "block.csv"\nprotocol = "steady"', 'file = "s.csv"\nprotocol = "straight"'),
        f"{P2}/s.csv": STRAIGHT}),
    _c("csv text number", check(), ["straight.csv", "'front_axle_torque_Nm', line 3", "not a number"], straight(STRAIGHT.replace("130.5244", "abc"))),
]


def fit(*argv: str, dataset: str = "tiny") -> tuple:
    return ("fit", dataset, *argv)


LONG_LOG = "time_s,front_axle_torque_Nm\n0,100\n1000000,200\n"
SHORT_LOG = "time_s,front_axle_torque_Nm\n0,100\n0.01,200\n0.02,300\n"
CHECKPOINT = '{"fingerprint": "0123", "x": [[0.1, '

FIT = [
    _c("--multistart 0", fit("--multistart", "0", "--out", "o"), ["--multistart", ">= 1"]),
    _c("a fleet of two names", fit("sub/tiny", "--out", "o"), ["two datasets are named 'tiny'"], {"sub/tiny": DIR}),
    _c("--max-iterations -1", fit("--max-iterations", "-1", "--out", "o"), ["--max-iterations", ">= 1"]),
    _c("--max-iterations 0", fit("--max-iterations", "0", "--out", "o"), ["--max-iterations", ">= 1"]),
    _c("adam with two starts", fit("--optimizer", "adam", "--multistart", "2", "--out", "o"), ["--optimizer", "runs one start"]),
    _c("--multistart 1e8", fit("--multistart", "100000000", "--out", "o", dataset=DS), ["campaign", "would need", "the limit is 8 GiB"]),
    _c("a log of 1e6 s", fit("--out", "o"), ["tiny", "1e+06 s", "would need"], straight(LONG_LOG)),
    _c("a log shorter than a step", fit("--dt-s", "0.05", "--out", "o"), ["straight.csv", "less than one step"], straight(SHORT_LOG)),
    _c("--dt-s 1e-9", fit("--dt-s", "1e-9", "--out", "o"), ["--dt-s", "valid range of sim.dt_s"]),
    _c("--free unknown", fit("--free", "ground.K", "--out", "o"), ["--free", "unknown vehicle field"]),
    _c("--free twice", fit("--free", "ground.K_m", "ground.K_m", "--out", "o"), ["--free ground.K_m: named twice"]),
    _c("--free bounds", fit("--free", "ground.K_m=a:b", "--out", "o"), ["--free", "ground.K_m"]),
    _c("--free bounds outside the field", fit("--free", "ground.K_m=-1:1e400", "--out", "o"),
       ["--free ground.K_m", "inside the field's valid range"]),
    _c("--free reversed", fit("--free", "ground.K_m=0.02:0.01", "--out", "o"), ["--free ground.K_m", "LO < HI"]),
    _c("--prior sd 0", fit("--free", "ground.K_m", "--prior", "ground.K_m=0.02:0", "--out", "o"), ["--prior", "SD > 0"]),
    _c("--prior not free", fit("--free", "ground.K_m", "--prior", "ground.f_r=0.02:0.005", "--out", "o"), ["--prior ground.f_r"]),
    _c("--huber 0", fit("--huber", "0", "--out", "o"), ["--huber", "> 0"]),
    _c("--resume without checkpoint", fit("--resume", "--out", "o"), ["--resume", "no checkpoint"]),
    _c("--resume truncated", fit("--resume", "--out", "o"), ["--resume", "checkpoint.json", "not valid JSON", "afresh"],
       {".o.partial/checkpoint.json": CHECKPOINT}),
    _c("--resume truncated in the folder", fit("--resume", "--out", "o"), ["--resume", "not valid JSON"],
       {"o/checkpoint.json": CHECKPOINT, "o/fit.json": "{}"}),
    _c("--resume empty", fit("--resume", "--out", "o"), ["--resume", "is empty"], {".o.partial/checkpoint.json": ""}),
    _c("--resume of another fit", fit("--resume", "--out", "o"), ["--resume", "different fit"],
       {".o.partial/checkpoint.json": '{"fingerprint": "0123"}'}),
    _c("--resume a list", fit("--resume", "--out", "o"), ["--resume", "different fit"], {".o.partial/checkpoint.json": "[1, 2]"}),
    _c("fit --out the dataset", fit("--out", "tiny"), ["--out tiny", "which tdyn fit does not write"]),
    _c("fit --out locked", fit("--out", "o"), ["--out o", "another tdyn job"], {".o.lock": LOCKED}),
    _c("fit --vehicle missing", fit("--vehicle", "nope.toml", "--out", "o"), ["nope.toml", "no such file"]),
    _c("fit --set 400 digits", fit("--set", f"ground.K_m={BIG}", "--out", "o"), ["ground.K_m", "does not fit a float"]),
    _c("fit semicolons", fit("--out", "o"), ["separated by semicolons"], straight(STRAIGHT.replace(",", ";"))),
    _c("fit torque drive", fit("--set", "driveline.drive=torque", "--out", "o"), ["driveline.drive = 'torque'"]),
]


def report(folder: str = "r") -> tuple:
    return ("report", folder)


REPORT = [
    _c("report no folder", report("nope"), ["nope", "no fit.json"]),
    _c("report truncated", report(), ["fit.json", "not valid JSON", "truncated"], {"r/fit.json": fit_json()[:40]}),
    _c("report empty", report(), ["fit.json", "is empty"], {"r/fit.json": ""}),
    _c("report {}", report(), ["fit.json", "'parameters' is missing"], {"r/fit.json": "{}"}),
    _c("report []", report(), ["fit.json", "must be a JSON object"], {"r/fit.json": "[]"}),
    _c("report estimate text", report(), ["parameters.ground.K_m.estimate", "malformed"],
       {"r/fit.json": fit_json(parameters={"ground.K_m": {"estimate": "x", "stderr": None, "ci95": [None, None]}})}),
    _c("report ci95", report(), ["ci95"], {"r/fit.json": fit_json(parameters={"ground.K_m": {"estimate": 1, "stderr": 1, "ci95": [1]}})}),
    _c("report correlation", report(), ["correlation.matrix"], {"r/fit.json": fit_json(correlation={"names": ["a"], "matrix": [[1, 2]]})}),
    _c("report directions", report(), ["identifiability.directions[0]"],
       {"r/fit.json": fit_json(identifiability={"directions": [{"status": "x"}], "poorly_determined": [], "notes": []})}),
    _c("report nuisance name", report(), ["nuisance.wobble", "not a sensor term", "offset, drift, gain, delay"],
       {"r/fit.json": fit_json(nuisance={"wobble": {"estimate": 1.0, "stderr": None}})}),
    _c("report adequacy flag", report(), ["adequacy.runs.a.white", "true or false"],
       {"r/fit.json": fit_json(adequacy={"runs": {"a": {"rms_over_sigma": 1.0, "white": "yes"}}, "warning": None})}),
    _c("report adequacy warning", report(), ["adequacy.warning"],
       {"r/fit.json": fit_json(adequacy={"runs": {"a": {"rms_over_sigma": 1.0, "white": True}}})}),
    _c("report profile ends", report(), ["profile.ground.K_m.ci95"],
       {"r/fit.json": fit_json(profile={"ground.K_m": {"ci95": [0.01, None], "open": [False, False], "kappa": 1.0}})}),
    _c("report at_bound", report(), ["parameters.ground.K_m.at_bound"],
       {"r/fit.json": fit_json(parameters={"ground.K_m": {"estimate": 1, "stderr": None, "ci95": [1, 2], "at_bound": 3}})}),
    _c("report binary", report(), ["fit.json", "binary"], {"r/fit.json": b"\x00\x01"}),
    _c("report fit.json folder", report(), ["fit.json", "is a folder"], {"r/fit.json": DIR}),
    _c("report 5000 digits", report(), ["fit.json", "not valid JSON", "4300 digits"], {"r/fit.json": fit_json(cost=0)[:-1] + f', "x": {HUGE}}}'}),
    _c("report traces damaged", report(), ["traces.npz", "cannot be read as .npz"], {"r/fit.json": fit_json(), "r/traces.npz": b"PK\x03\x04xx"}),
    _c("report traces empty", report(), ["traces.npz"], {"r/fit.json": fit_json(), "r/traces.npz": b""}),
    _c("report traces lack labels", report(), ["traces.npz", "no array 'labels'"],
       {"r/fit.json": fit_json(), "r/traces.npz": traces(labels=None)}),
    _c("report traces of other shapes", report(), ["traces.npz", "array 'model' has shape (2, 2, 3)"],
       {"r/fit.json": fit_json(), "r/traces.npz": traces(model=np.zeros((2, 2, 3)))}),
    _c("report traces of text", report(), ["traces.npz", "array 'measured'"],
       {"r/fit.json": fit_json(), "r/traces.npz": traces(measured=np.full((1, 2, 3), "x"))}),
]

CASES = SIMULATE + OUT + SWEEP + STUDY + SYNTH + CHECK + FIT + REPORT
