"""Reading back what a fit wrote (docs/model.md section 8.1): fit.json and traces.npz, checked against
the shape `tdyn report` and the plots read, so a damaged, truncated or foreign file is refused in one
line (ParamError) naming the file and the first field that does not fit, instead of failing half-way
through a table or a figure.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from tdyn import reading
from tdyn.identify import sensor
from tdyn.params import ParamError

NUMBER = (int, float)
OPTIONAL = (int, float, type(None))
# fit.json's fields that the summary table and the plots read: {field: type}.
TOP = {"parameters": dict, "cost": NUMBER, "iterations": int, "stop_reason": str, "multistart": dict,
       "n_data": int, "dof": int, "residual_scale": OPTIONAL, "sigma_Nm": NUMBER, "covariance_method": str,
       "identifiability": dict, "cost_history": list, "optimizer": str, "correlation": dict}
PARAMETER = {"estimate": NUMBER, "stderr": OPTIONAL, "ci95": list}
MULTISTART = {"starts": int, "same_optimum": int}
IDENTIFIABILITY = {"directions": list, "poorly_determined": list, "notes": list}
DIRECTION = {"status": str, "text": str, "relative": NUMBER, "sd": OPTIONAL}
LUMPED = {"estimate": NUMBER, "stderr": OPTIONAL, "unit": str}
# The optional sections of the report's sensor, adequacy and profile lines (report.sensor_lines,
# adequacy_lines, profile_lines): each entry's fields.
NUISANCE = {"estimate": NUMBER, "stderr": OPTIONAL}
ADEQUACY_RUN = {"rms_over_sigma": NUMBER}  # and "white", a bool
PROFILE = {"ci95": list, "open": list, "kappa": NUMBER}
TRACES = ("t", "measured", "model", "mask", "labels", "targets")


def _fits(v) -> bool:
    """Not a bool, and an integer only where it fits a float (the table formats numbers as floats)."""
    return not isinstance(v, bool) and (not isinstance(v, int) or abs(v) < 2**1023)


def _fields(obj, spec: dict, where: str, path: Path) -> dict:
    """obj as a dict holding every field of spec with its type; ParamError naming the first that does not."""
    if not isinstance(obj, dict):
        raise ParamError(f"{path}: {where or 'the file'} must be a JSON object; not a fit.json of tdyn fit "
                         "(damaged? run tdyn fit again)")
    for key, kind in spec.items():
        v = obj.get(key, ParamError)
        if v is ParamError or not isinstance(v, kind) or not _fits(v):
            name = f"{where}.{key}" if where else key
            raise ParamError(f"{path}: field {name!r} is {'missing' if v is ParamError else 'malformed'}; "
                             "not a fit.json of tdyn fit (damaged? run tdyn fit again)")
    return obj


def _numbers(values, where: str, path: Path, optional: bool = True) -> None:
    ok = lambda v: (v is None and optional) or (isinstance(v, NUMBER) and _fits(v))
    if not isinstance(values, list) or not all(ok(v) for v in values):
        raise ParamError(f"{path}: field {where!r} must be a list of numbers; not a fit.json of tdyn fit")


def check_fit(fit, path: Path) -> dict:
    """fit.json's value, refused unless it has every field (and type) the report reads."""
    _fields(fit, TOP, "", path)
    for name, p in fit["parameters"].items():
        _fields(p, PARAMETER, f"parameters.{name}", path)
        _numbers(p["ci95"], f"parameters.{name}.ci95", path)
        if len(p["ci95"]) != 2:
            raise ParamError(f"{path}: field 'parameters.{name}.ci95' must be [lo, hi]")
        for key in ("truth", "error_rel"):
            if key in p:
                _numbers([p[key]], f"parameters.{name}.{key}", path, optional=False)
        if not isinstance(p.get("at_bound"), (str, type(None))):
            raise ParamError(f"{path}: field 'parameters.{name}.at_bound' must be a string or null")
    _fields(fit["multistart"], MULTISTART, "multistart", path)
    ident = _fields(fit["identifiability"], IDENTIFIABILITY, "identifiability", path)
    for i, d in enumerate(ident["directions"]):
        _fields(d, DIRECTION, f"identifiability.directions[{i}]", path)
    for key in ("poorly_determined", "notes"):
        if not all(isinstance(s, str) for s in ident[key]):
            raise ParamError(f"{path}: field 'identifiability.{key}' must be a list of strings")
    for name, v in _entries(fit, "lumped", LUMPED, path).items():
        if "truth" in v or "error_rel" in v:
            _numbers([v.get("truth"), v.get("error_rel")], f"lumped.{name}.truth", path, optional=False)
    _optional_sections(fit, path)
    _numbers(fit["cost_history"], "cost_history", path, optional=False)
    corr = _fields(fit["correlation"], {"names": list, "matrix": list}, "correlation", path)
    for row in corr["matrix"]:
        _numbers(row, "correlation.matrix", path)
        if len(row) != len(corr["names"]):
            raise ParamError(f"{path}: field 'correlation.matrix' must be square over correlation.names")
    return fit


def _section(obj, key: str, where: str, path: Path) -> dict:
    """obj[key] as a dict ({} when absent); ParamError when it is something else."""
    return _fields(obj, {key: dict}, where, path)[key] if key in obj else {}


def _entries(obj, key: str, spec: dict, path: Path, where: str = "") -> dict:
    """obj[key] (absent: {}) as a dict of entries that each hold spec's fields."""
    section = _section(obj, key, where, path)
    for name, v in section.items():
        _fields(v, spec, f"{where}{'.' if where else ''}{key}.{name}", path)
    return section


def _optional_sections(fit, path: Path) -> None:
    """The sensor terms ("nuisance"), the adequacy diagnostics and the profile intervals, where present."""
    for name, v in _entries(fit, "nuisance", NUISANCE, path).items():
        if name.split("[")[0] not in sensor.UNITS:
            raise ParamError(f"{path}: field 'nuisance.{name}' is not a sensor term ({', '.join(sensor.UNITS)})")
        if "truth" in v:
            _numbers([v["truth"]], f"nuisance.{name}.truth", path, optional=False)
    adequacy = _section(fit, "adequacy", "", path)
    runs = _entries(adequacy, "runs", ADEQUACY_RUN, path, "adequacy")
    if runs:  # an empty adequacy ({}: too few data to judge) has neither runs nor a warning
        if not isinstance(adequacy.get("warning", 0), (str, type(None))):
            raise ParamError(f"{path}: field 'adequacy.warning' must be a string or null")
        for name, v in runs.items():
            if not isinstance(v.get("white"), bool):
                raise ParamError(f"{path}: field 'adequacy.runs.{name}.white' must be true or false")
    for name, v in _entries(fit, "profile", PROFILE, path).items():
        _numbers(v["ci95"], f"profile.{name}.ci95", path, optional=False)
        if len(v["ci95"]) != 2 or len(v["open"]) != 2 or not all(isinstance(o, bool) for o in v["open"]):
            raise ParamError(f"{path}: fields 'profile.{name}.ci95' and '.open' must be [lo, hi] numbers and flags")


def read_fit(path: Path) -> dict:
    """fit.json read and checked (check_fit)."""
    return check_fit(reading.read_json(path, "the fit.json of tdyn fit"), path)


def read_traces(path: Path) -> dict:
    """traces.npz as a mapping of arrays, refused unless it holds TRACES with consistent shapes:
    measured, model and mask [C, R, N], t [N], labels [R], targets [C]."""
    reading.read_bytes(path, "the traces.npz of tdyn fit")
    try:
        with np.load(path, allow_pickle=False) as npz:
            tr = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        raise ParamError(f"{path}: cannot be read as .npz ({type(err).__name__}); damaged? run tdyn fit again") from None
    missing = [k for k in TRACES if k not in tr]
    if missing:
        raise ParamError(f"{path}: has no array {missing[0]!r}; not a traces.npz of tdyn fit")
    if tr["measured"].ndim != 3:
        raise ParamError(f"{path}: array 'measured' has shape {tr['measured'].shape}, not [channels, runs, steps]")
    C, R, N = tr["measured"].shape
    shapes = {"model": (C, R, N), "mask": (C, R, N), "t": (N,), "labels": (R,), "targets": (C,)}
    for k, shape in {"measured": (C, R, N), **shapes}.items():
        kinds = "U" if k in ("labels", "targets") else "fiub"
        if tr[k].shape != shape or tr[k].dtype.kind not in kinds:
            raise ParamError(f"{path}: array {k!r} has shape {tr[k].shape} and type {tr[k].dtype}, not those of a "
                             "traces.npz of tdyn fit")
    return tr
