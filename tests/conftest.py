"""Shared test setup: float64 (set here, by the test entry point, as docs/model.md section 2 asks) and vehicle files."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
# One persistent compile cache for the test session's processes: the pytest-xdist workers (pyproject
# addopts) compile many of the same programs (the reference vehicle's steady state and rollouts).
jax.config.update("jax_compilation_cache_dir", str(ROOT / ".pytest_cache" / "jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)  # the small programs too, as the CLI
VEHICLE = ROOT / "data" / "ewh35" / "vehicle.toml"
BAD_VEHICLES = Path(__file__).resolve().parent / "data" / "bad_vehicles"

DELETE = object()  # a value for tmp_vehicle's changes: remove the field


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    return repr(v)


def write_toml(path: Path, raw: dict) -> Path:
    """A minimal TOML writer for vehicle mappings: tables of scalars and [[body.added_mass]] arrays."""
    lines: list[str] = []
    for section, table in raw.items():
        lines.append(f"[{section}]")
        arrays = {k: v for k, v in table.items() if isinstance(v, list)}
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items() if k not in arrays)
        for k, items in arrays.items():
            for item in items:
                lines += ["", f"[[{section}.{k}]]"]
                lines.extend(f"{ik} = {_toml_value(iv)}" for ik, iv in item.items())
        lines.append("")
    path.write_text("\n".join(lines))
    return path


@pytest.fixture(scope="session")
def vehicle_path() -> Path:
    """The reference vehicle, data/ewh35/vehicle.toml."""
    return VEHICLE


@pytest.fixture(scope="session")
def vehicle_raw() -> dict:
    """The reference vehicle file as read by tomllib (the values the tests compare against)."""
    with open(VEHICLE, "rb") as fh:
        return tomllib.load(fh)


@pytest.fixture
def tmp_vehicle(tmp_path):
    """A function writing a modified copy of the reference vehicle; returns the new file's path.

    tmp_vehicle({"body.cog_x_m": 1.2, "tire.k_z_N_per_m": DELETE}, added_mass=[{...}], name="v.toml")
    """
    counter = iter(range(10**6))

    def make(changes: dict | None = None, added_mass: list[dict] | None = None, name: str | None = None) -> Path:
        with open(VEHICLE, "rb") as fh:
            raw = tomllib.load(fh)
        for dotted, value in (changes or {}).items():
            section, key = dotted.split(".")
            table = raw.setdefault(section, {})
            if value is DELETE:
                del table[key]
            else:
                table[key] = value
        if added_mass is not None:
            raw["body"]["added_mass"] = added_mass
        return write_toml(tmp_path / (name or f"vehicle_{next(counter)}.toml"), raw)

    return make


def on_lete_sand(params):
    """params on LETE sand (Wong's table; docs/model.md section 9): Bekker ground with its moduli and shear fields,
    the rigid-tread Janosi-Hanamoto shear (as data/ewh35/vehicle-sand.toml)."""
    import jax.numpy as jnp

    sand = dict(type="bekker", shear="janosi", c_Pa=1.3e3, phi_deg=31.1, K_m=0.012, n=0.79, k_c_N_per_m_n1=102e3, k_phi_N_per_m_n2=5301e3)
    sand = {k: v if isinstance(v, str) else jnp.asarray(v) for k, v in sand.items()}
    return dataclasses.replace(params, ground=dataclasses.replace(params.ground, **sand))


def reference_vehicle(drive: str = "speed"):
    """The reference vehicle (data/ewh35) with a chosen drive source: physics tests of the tire-ground
    chain use the prescribed-speed drive, so they do not depend on the hydraulics."""
    import tdyn

    return tdyn.load_vehicle(VEHICLE, [("driveline.drive", drive)])
