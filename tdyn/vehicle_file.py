"""The vehicle file: reading TOML, `--set` overrides, validation against the schema, and writing back.

The schema is tdyn.params.SCHEMA (docs/model.md section 4), read off the field declarations of the params
pytrees. Loading refuses unknown fields, missing required fields, values that are not finite numbers
and values outside the valid range, with one line that names the file, the field, the value and the
range; `_cross_checks` adds the relations between fields that single-field ranges cannot express.
`from_dict` turns the checked mapping into VehicleParams and `to_dict` / `dumps_toml` write it back.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from tdyn.params import (
    ADDED,
    BEKKER_ONLY,
    CHOICES,
    SCHEMA,
    SECTIONS,
    Array,
    ParamError,
    Spec,
    VehicleParams,
)
from tdyn import reading
from tdyn.reading import NotANumber, finite_float, loads_toml, number_text


def _number(where: str, name: str, value: Any, valid: str = "") -> float:
    """A TOML value as a finite float, or a ParamError naming the field and its valid range."""
    valid = f" (valid range {valid})" if valid else ""
    try:
        return finite_float(value)
    except NotANumber as err:
        raise ParamError(f"{where}: {name} = {number_text(value)} {err}{valid}") from None


def _check_table(where: str, prefix: str, table: dict, specs: dict[str, Spec], choices: dict) -> dict:
    """One TOML table checked field by field against its specs and choices; defaults filled in."""
    known = set(specs) | set(choices)
    for key in table:
        if key not in known:
            raise ParamError(
                f"{where}: unknown field {prefix}.{key}; known fields of [{prefix}]: {', '.join(sorted(known))}"
            )
    out: dict[str, Any] = {}
    for key, options in choices.items():
        value = table.get(key, options[0])
        if value not in options:
            raise ParamError(f"{where}: {prefix}.{key} = {value!r} is not one of {', '.join(map(repr, options))}")
        out[key] = value
    for key, spec in specs.items():
        if key not in table:
            if spec.default is None:
                raise ParamError(f"{where}: missing required field {prefix}.{key} (valid range {spec.range_text()})")
            out[key] = spec.default
            continue
        v = _number(where, f"{prefix}.{key}", table[key], spec.range_text())
        if not spec.contains(v):
            raise ParamError(f"{where}: {prefix}.{key} = {v:g} is outside the valid range {spec.range_text()}")
        out[key] = v
    return out


def _cross_checks(where: str, s: dict[str, dict]) -> None:
    """Relations between fields that single-field ranges cannot express."""
    b, t, g = s["body"], s["tire"], s["ground"]
    L = b["wheelbase_m"]
    if not 0.0 < b["cog_x_m"] < L:
        raise ParamError(f"{where}: body.cog_x_m = {b['cog_x_m']:g} is outside the wheelbase (0, {L:g}) m")
    half = b["track_m"] / 2
    if not -half < b["cog_y_m"] < half:
        raise ParamError(f"{where}: body.cog_y_m = {b['cog_y_m']:g} is outside the track (-{half:g}, {half:g}) m")
    m = b["mass_kg"] + sum(a["mass_kg"] for a in b["added_mass"])
    x_g = (b["mass_kg"] * b["cog_x_m"] + sum(a["mass_kg"] * a["x_m"] for a in b["added_mass"])) / m
    if not 0.0 < x_g < L:
        raise ParamError(f"{where}: body.added_mass moves the combined CoG to x = {x_g:g} m, outside the wheelbase (0, {L:g}) m")
    if t["section_height_m"] >= t["r0_m"]:
        raise ParamError(
            f"{where}: tire.section_height_m = {t['section_height_m']:g} must be below tire.r0_m = {t['r0_m']:g} m"
        )
    _hydraulic_checks(where, s["hydraulics"])
    if g["type"] == "hard":
        for key in BEKKER_ONLY:
            if key in s["_given_ground"]:
                raise ParamError(f"{where}: ground.{key} applies only to ground.type = 'bekker' (this file has 'hard')")


# Pairs of hydraulic fields where the first must exceed the second: (high, low, unit, reason).
ORDERED_HYDRAULICS = (
    ("relief_Pa", "cutoff_Pa", "Pa", ""),
    ("pump_n1_rpm", "pump_n0_rpm", "rpm", ""),
    ("engine_rated_rpm", "engine_peak_torque_rpm", "rpm", " (the full-load curve runs from peak torque to rated power)"),
    ("engine_max_rpm", "engine_idle_rpm", "rpm", ""),
)


def _hydraulic_checks(where: str, h: dict) -> None:
    """The relations docs/model.md section 3.5 needs: a motor shift without chatter, and the orderings above."""
    up, dn, eps = h["motor_shift_up_Pa"], h["motor_shift_down_Pa"], h["motor_eps_min"]
    if not dn < eps * up:
        raise ParamError(
            f"{where}: hydraulics.motor_shift_down_Pa = {dn:g} must be below motor_eps_min * motor_shift_up_Pa "
            f"= {eps * up:g} Pa, or the motor shift chatters (after a shift up the pressure falls to eps_min*p_up)"
        )
    for hi, lo, unit, why in ORDERED_HYDRAULICS:
        if not h[hi] > h[lo]:
            raise ParamError(f"{where}: hydraulics.{hi} = {h[hi]:g} must be above hydraulics.{lo} = {h[lo]:g} {unit}{why}")


def derived_k_z(tire: dict) -> float:
    """k_z = pi * (p_i + p_c) * sqrt(D * B) [N/m]: Hadekel-type relation (docs/model.md section 3.1), D = 2 r0."""
    return math.pi * (tire["p_i_Pa"] + tire["p_c_Pa"]) * math.sqrt(2.0 * tire["r0_m"] * tire["section_width_m"])


def _static_choices(section: str) -> dict:
    """{field: options} of the static string fields of a section."""
    return {k: v for (sec, k), v in CHOICES.items() if sec == section}


def validate(raw: dict, where: str = "<vehicle>") -> dict[str, dict]:
    """Check a raw TOML mapping against the schema; return plain dicts of floats and choices."""
    for key in raw:
        if key not in SECTIONS:
            raise ParamError(f"{where}: unknown section [{key}]; known sections: {', '.join(SECTIONS)}")
    out: dict[str, dict] = {}
    for section in SECTIONS:
        table = raw.get(section, {})
        if not isinstance(table, dict):
            raise ParamError(f"{where}: [{section}] must be a table, not {section} = {table!r}")
        table = dict(table)
        added = table.pop("added_mass", []) if section == "body" else None
        if section == "body" and "body" not in raw:
            raise ParamError(f"{where}: missing section [body]")
        out[section] = _check_table(where, section, table, SCHEMA[section], _static_choices(section))
        if section == "body":
            if not isinstance(added, list) or not all(isinstance(a, dict) for a in added):
                raise ParamError(f"{where}: body.added_mass must be an array of tables ([[body.added_mass]])")
            out["body"]["added_mass"] = [
                _check_table(where, f"body.added_mass[{i}]", a, SCHEMA["body.added_mass"], {})
                for i, a in enumerate(added)
            ]
    out["_given_ground"] = set(raw.get("ground", {}))
    _cross_checks(where, out)
    del out["_given_ground"]
    if math.isnan(out["tire"]["k_z_N_per_m"]):
        out["tire"]["k_z_N_per_m"] = derived_k_z(out["tire"])
    return out


def check_partial(raw: dict, where: str, error=ParamError) -> None:
    """A partial vehicle mapping (a truth file): known sections and fields, each value a finite number
    in its field's range or one of its choices; the relations between fields are checked once it is
    laid over a whole vehicle."""
    for section, table in raw.items():
        if section not in SECTIONS:
            raise error(f"{where}: unknown section [{section}]; known sections: {', '.join(SECTIONS)}")
        if not isinstance(table, dict):
            raise error(f"{where}: [{section}] must be a table, not {section} = {number_text(table)}")
        specs, choices = SCHEMA[section], _static_choices(section)
        for key, value in table.items():
            name = f"{section}.{key}"
            if key in choices:
                if value not in choices[key]:
                    raise error(f"{where}: {name} = {number_text(value)} is not one of {', '.join(map(repr, choices[key]))}")
            elif key not in specs:
                raise error(f"{where}: unknown field {name}; known fields of [{section}]: "
                            f"{', '.join(sorted([*specs, *choices]))}")
            else:
                try:
                    v = finite_float(value)
                except NotANumber as err:
                    raise error(f"{where}: {name} = {number_text(value)} {err} (valid range "
                                f"{specs[key].range_text()})") from None
                if not specs[key].contains(v):
                    raise error(f"{where}: {name} = {v:g} is outside the valid range {specs[key].range_text()}")


def _arr(v) -> Array:
    return jnp.asarray(v, dtype=jnp.result_type(float))


def from_dict(raw: dict, where: str = "<vehicle>") -> VehicleParams:
    """Validated params from a TOML-shaped mapping (as read from a vehicle file)."""
    s = validate(raw, where)
    sections = {}
    for section, cls in SECTIONS.items():
        table = dict(s[section])
        added = table.pop("added_mass", None)
        kw = {k: (v if isinstance(v, str) else _arr(v)) for k, v in table.items()}
        for key, name in (ADDED.items() if added is not None else ()):
            kw[name] = _arr(np.array([a[key] for a in added], dtype=float).reshape(-1))
        sections[section] = cls(**kw)
    return VehicleParams(**sections)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one `--set section.field=value` override; the value is read as a TOML value (a string
    where it is not one)."""
    if "=" not in text:
        raise ParamError(f"{text!r}: expected section.field=value, e.g. body.cog_x_m=1.2", argument="overrides")
    name, value = text.split("=", 1)
    name, value = name.strip(), value.strip()
    try:
        parsed = loads_toml(f"v = {value}", "--set")
    except ParamError:
        return name, value
    if set(parsed) != {"v"}:
        raise ParamError(f"{name}={value!r}: expected one value", argument="overrides")
    return name, parsed["v"]


def apply_overrides(raw: dict, overrides: list[tuple[str, Any]]) -> dict:
    """A copy of the raw TOML mapping with dotted-name overrides applied (validated later)."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}
    for name, value in overrides:
        parts = name.split(".")
        if len(parts) != 2:
            raise ParamError(f"{name}: expected section.field (e.g. body.cog_x_m)", argument="overrides")
        section, key = parts
        if section not in SECTIONS:
            raise ParamError(f"{name}: unknown section {section!r}; known sections: {', '.join(SECTIONS)}",
                             argument="overrides")
        raw.setdefault(section, {})[key] = value
    return raw


def read_toml(path: str | Path) -> dict:
    """The raw mapping of a TOML file; a one-line ParamError where it is missing, not a readable text
    file or malformed (tdyn.reading)."""
    return reading.read_toml(path, "a TOML file")


def load_vehicle(path: str | Path, overrides: list[tuple[str, Any]] = ()) -> VehicleParams:
    """Read, override and validate a vehicle TOML file (docs/model.md section 4)."""
    raw = apply_overrides(read_toml(path), list(overrides))
    return from_dict(raw, str(path))


def to_dict(params: VehicleParams) -> dict:
    """The TOML-shaped mapping of params (the inverse of from_dict for concrete values)."""
    out: dict[str, dict] = {}
    for section in SECTIONS:
        sub = getattr(params, section)
        values = {f.name: getattr(sub, f.name) for f in dataclasses.fields(sub) if not f.metadata.get("table")}
        out[section] = {k: (v if isinstance(v, str) else float(v)) for k, v in values.items()}
    columns = [np.atleast_1d(np.asarray(getattr(params.body, name))) for name in ADDED.values()]
    out["body"]["added_mass"] = [dict(zip(ADDED, map(float, row))) for row in zip(*columns)]
    if params.ground.type == "hard":
        for key in BEKKER_ONLY:
            out["ground"].pop(key)
    return out


def dumps_toml(d: dict) -> str:
    """Write a TOML-shaped mapping of floats, strings and [[body.added_mass]] tables."""
    lines: list[str] = []
    def value(v):
        return f'"{v}"' if isinstance(v, str) else repr(float(v))
    for section, table in d.items():
        lines.append(f"[{section}]")
        for k, v in table.items():
            if k != "added_mass":
                lines.append(f"{k} = {value(v)}")
        for a in table.get("added_mass", []):
            lines.append("")
            lines.append(f"[[{section}.added_mass]]")
            lines.extend(f"{k} = {value(v)}" for k, v in a.items())
        lines.append("")
    return "\n".join(lines)
