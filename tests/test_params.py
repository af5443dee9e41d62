"""Parameter pytrees, the vehicle TOML schema and its refusals (docs/model.md section 4, 8; tdyn/params.py, tdyn/vehicle_file.py)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import BAD_VEHICLES, DELETE

import tdyn
from tdyn import params as P
from tdyn.params import ParamError

STATIC = {("ground", "type"), ("ground", "shear"), ("driveline", "axle_diff"), ("driveline", "centre"), ("driveline", "drive")}


@pytest.fixture(scope="module")
def ref(vehicle_path):
    return P.load_vehicle(vehicle_path)


def leaf_names(params) -> list[str]:
    return [
        f"{section}.{f.name}"
        for section in P.SECTIONS
        for f in dataclasses.fields(getattr(params, section))
        if (section, f.name) not in STATIC
    ]


# --- loading the reference file ----------------------------------------------------------------


def test_reference_vehicle_values_match_the_file(ref, vehicle_raw):
    for section, table in vehicle_raw.items():
        for key, value in table.items():
            got = P.get_field(ref, f"{section}.{key}")
            if isinstance(value, str):
                assert got == value, f"{section}.{key}"
            else:
                assert isinstance(got, jax.Array) and got.shape == ()
                assert got.dtype == jnp.float64
                assert float(got) == value, f"{section}.{key}"


def test_public_loader_is_the_params_loader(vehicle_path, ref):
    assert tdyn.load_vehicle is P.load_vehicle
    assert isinstance(ref, tdyn.VehicleParams)


def test_k_z_derived_from_pressures_when_omitted(tmp_vehicle, vehicle_raw):
    t = vehicle_raw["tire"]
    p = P.load_vehicle(tmp_vehicle({"tire.k_z_N_per_m": DELETE}))
    expected = math.pi * (t["p_i_Pa"] + t["p_c_Pa"]) * math.sqrt(2.0 * t["r0_m"] * t["section_width_m"])
    assert float(p.tire.k_z_N_per_m) == pytest.approx(expected, rel=1e-12)
    # The file's comment: 0.933e6 N/m for the 405/70-20 tire at 4.0 + 0.5 bar.
    assert float(p.tire.k_z_N_per_m) == pytest.approx(0.933e6, rel=1e-3)
    # Derived from the pressures after overrides, so a pressure change moves it.
    p2 = P.load_vehicle(tmp_vehicle({"tire.k_z_N_per_m": DELETE, "tire.p_i_Pa": 3.0e5}))
    assert float(p2.tire.k_z_N_per_m) == pytest.approx(expected * 3.5 / 4.5, rel=1e-12)


def test_given_k_z_is_kept(ref, vehicle_raw):
    assert float(ref.tire.k_z_N_per_m) == vehicle_raw["tire"]["k_z_N_per_m"]


def test_no_added_mass_gives_arrays_of_shape_0(ref):
    b = ref.body
    for a in (b.added_mass_kg, b.added_x_m, b.added_y_m, b.added_h_m):
        assert isinstance(a, jax.Array) and a.shape == (0,) and a.dtype == jnp.float64


def test_added_masses_become_arrays_of_shape_n(tmp_vehicle):
    blocks = [
        {"mass_kg": 600.0, "x_m": 2.6, "y_m": 0.0, "h_m": 1.2},
        {"mass_kg": 0.0, "x_m": 0.2, "y_m": -0.3, "h_m": 1.0},
        {"mass_kg": 250.0, "x_m": 1.0, "h_m": 0.8},  # y_m omitted: default 0
    ]
    b = P.load_vehicle(tmp_vehicle(added_mass=blocks)).body
    for name, key in (("added_mass_kg", "mass_kg"), ("added_x_m", "x_m"), ("added_y_m", "y_m"), ("added_h_m", "h_m")):
        a = getattr(b, name)
        assert a.shape == (3,) and a.dtype == jnp.float64
        np.testing.assert_array_equal(np.asarray(a), [blk.get(key, 0.0) for blk in blocks])
    single = P.load_vehicle(tmp_vehicle(added_mass=blocks[:1])).body
    assert single.added_mass_kg.shape == (1,)


def test_defaults_applied_for_optional_fields(tmp_path):
    """Only the required fields given: every optional field takes its schema default."""
    from conftest import write_toml

    raw = {
        "body": {"mass_kg": 7500.0, "wheelbase_m": 2.8, "track_m": 1.9, "cog_x_m": 1.4, "cog_h_m": 1.2,
                 "yaw_inertia_kg_m2": 2.0e4},
        "tire": {"r0_m": 0.538, "section_width_m": 0.405, "section_height_m": 0.284, "p_i_Pa": 4.0e5},
        "ground": {"phi_deg": 38.7, "K_m": 0.015},
    }
    p = P.load_vehicle(write_toml(tmp_path / "minimal.toml", raw))
    for section, specs in P.SCHEMA.items():
        if section == "body.added_mass":
            continue
        for key, spec in specs.items():
            got = float(P.get_field(p, f"{section}.{key}"))
            if key in raw.get(section, {}):
                assert got == raw[section][key]
            elif key == "k_z_N_per_m":
                assert got == pytest.approx(P.derived_k_z({"p_i_Pa": 4.0e5, "p_c_Pa": 0.5e5, "r0_m": 0.538,
                                                           "section_width_m": 0.405}), rel=1e-12)
            else:
                assert got == spec.default, f"{section}.{key}"
    # A few defaults spelled out (docs/model.md section 4, 9).
    assert float(p.body.cog_y_m) == 0.0
    assert float(p.tire.p_c_Pa) == 0.5e5
    assert float(p.ground.f_r) == 0.02
    assert float(p.sim.dt_s) == 0.002
    assert float(p.driveline.gear_ratio) == 26.85
    assert (p.ground.type, p.driveline.axle_diff, p.driveline.centre, p.driveline.drive) == (
        "hard", "nospin", "rigid", "speed")
    assert p.body.added_mass_kg.shape == (0,)


# --- pytree ---------------------------------------------------------------------------------------


def test_leaves_are_arrays_and_static_fields_are_not_leaves(ref):
    leaves = jax.tree.leaves(ref)
    assert all(isinstance(x, jax.Array) for x in leaves)
    assert len(leaves) == len(leaf_names(ref))
    assert not any(isinstance(x, str) for x in leaves)
    # The static fields live in the tree structure: changing one changes the treedef, not the leaves.
    treedef = jax.tree.structure(ref)
    for section, key in STATIC:
        sub = getattr(ref, section)
        other = next(c for c in P.CHOICES[(section, key)] if c != getattr(sub, key))
        changed = dataclasses.replace(ref, **{section: dataclasses.replace(sub, **{key: other})})
        assert jax.tree.structure(changed) != treedef
        assert len(jax.tree.leaves(changed)) == len(leaves)


def test_params_pass_through_jit_and_tree_map(ref):
    doubled = jax.tree.map(lambda x: 2 * x, ref)
    assert float(doubled.body.mass_kg) == 2 * float(ref.body.mass_kg)
    assert doubled.ground.type == ref.ground.type
    total = jax.jit(lambda p: p.body.mass_kg + jnp.sum(p.body.added_mass_kg))(ref)
    assert float(total) == float(ref.body.mass_kg)


def test_set_field_and_get_field_by_dotted_name(ref):
    p = P.set_field(ref, "body.cog_x_m", 1.2)
    assert float(P.get_field(p, "body.cog_x_m")) == 1.2
    assert float(P.get_field(ref, "body.cog_x_m")) == 1.512  # the original is untouched
    assert P.get_field(p, "ground.K_m") is ref.ground.K_m  # everything else shared
    # Traced values may be set: a gradient through set_field.
    g = jax.grad(lambda k: P.get_field(P.set_field(ref, "ground.K_m", k), "ground.K_m") ** 2)(0.015)
    assert float(g) == pytest.approx(0.03)
    assert P.get_field(ref, "driveline.axle_diff") == "nospin"


def test_to_dict_dumps_toml_round_trip(ref, tmp_path, tmp_vehicle):
    with_block = P.load_vehicle(tmp_vehicle(
        {"ground.type": "bekker", "ground.n": 0.79, "driveline.axle_diff": "open"},
        added_mass=[{"mass_kg": 600.0, "x_m": 2.6, "y_m": 0.1, "h_m": 1.2}]))
    for i, p in enumerate((ref, with_block)):
        path = tmp_path / f"round_trip_{i}.toml"
        path.write_text(P.dumps_toml(P.to_dict(p)))
        back = P.load_vehicle(path)
        assert jax.tree.structure(back) == jax.tree.structure(p)
        for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(p)):
            assert a.shape == b.shape
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert P.to_dict(back) == P.to_dict(p)
    assert with_block.body.added_mass_kg.shape == (1,)
    assert with_block.ground.type == "bekker" and float(with_block.ground.n) == 0.79


# --- refusals -------------------------------------------------------------------------------------

# file -> (texts the one-line message must contain: the dotted field, the value, the valid range).
BAD = {
    "unknown_field": ["body.cog_z_m", "unknown field"],
    "unknown_section": ["[tyre]", "unknown section"],
    "missing_required": ["body.wheelbase_m", "missing", "[0.5, 10] m"],
    "negative_mass": ["body.mass_kg", "-15900", "(100, 100000] kg"],
    "mass_in_tonnes": ["body.mass_kg", "= 15.9 ", "(100, 100000] kg"],
    "r0_in_mm": ["tire.r0_m", "= 538 ", "[0.1, 3] m"],
    "pressure_in_bar": ["tire.p_i_Pa", "= 4 ", "[10000, 2e+06] Pa"],
    "cog_x_behind_rear_axle": ["body.cog_x_m", "= 3.1 ", "wheelbase (0, 2.8) m"],
    "cog_x_on_front_axle": ["body.cog_x_m", "= 0 ", "(0, 10) m"],
    "cog_x_ahead_of_front_axle": ["body.cog_x_m", "= -0.4 ", "(0, 10) m"],
    "cog_y_outside_track": ["body.cog_y_m", "= 1.2 ", "track (-0.95, 0.95) m"],
    "k_z_zero": ["tire.k_z_N_per_m", "= 0 ", "(10000, 1e+08] N/m"],
    "k_z_negative": ["tire.k_z_N_per_m", "= -930000 ", "(10000, 1e+08] N/m"],
    "nan_value": ["ground.phi_deg", "nan", "[0, 60) deg"],
    "string_for_number": ["body.cog_h_m", "'1.5'", "not a number", "[0.1, 5] m"],
    "bad_choice": ["driveline.axle_diff", "'limited'", "'nospin'", "'locked'", "'open'"],
    "bekker_field_on_hard_ground": ["ground.n", "'bekker'", "'hard'"],
    "section_height_not_below_r0": ["tire.section_height_m", "= 0.538 ", "tire.r0_m"],
    "added_mass_moves_cog": ["body.added_mass", "x = 3.256 m", "wheelbase (0, 2.8) m"],
    "malformed_toml": ["malformed TOML", "line 10"],
    "section_not_a_table": ["[sim]", "'default'", "must be a table"],
}


def bad_files() -> list[Path]:
    return sorted(BAD_VEHICLES.glob("*.toml"))


def test_every_bad_vehicle_file_has_an_expected_message():
    assert sorted(p.stem for p in bad_files()) == sorted(BAD)


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_vehicle_refused_with_a_one_line_message(name):
    path = BAD_VEHICLES / f"{name}.toml"
    with pytest.raises(ParamError) as info:
        P.load_vehicle(path)
    msg = str(info.value)
    assert "\n" not in msg and "\r" not in msg
    assert msg.startswith(f"{path}: ")
    for text in BAD[name]:
        assert text in msg, f"{text!r} not in {msg!r}"


def test_bad_vehicle_files_differ_from_the_reference_by_one_change(vehicle_path):
    """They double as examples: a copy of the reference with one thing changed (plus a header)."""
    import difflib

    ref_lines = vehicle_path.read_text().splitlines()
    for path in bad_files():
        lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("# BAD VEHICLE")
                 and not ln.startswith("# A copy of data/ewh35")]
        changed = [op for op in difflib.SequenceMatcher(a=ref_lines, b=lines).get_opcodes() if op[0] != "equal"]
        assert 1 <= len(changed) <= 2, (path.name, changed)  # one edit (a move is a delete and an insert)


def test_missing_file_refused(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ParamError) as info:
        P.load_vehicle(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and "no such file" in msg


@pytest.mark.parametrize("content", [b"[body]\nmass_kg = 1\xff\n", None])
def test_unreadable_file_refused(tmp_path, content):
    """Not UTF-8, or a folder: still a ParamError, not a traceback."""
    path = tmp_path / "v.toml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(ParamError) as info:
        P.load_vehicle(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


@pytest.mark.parametrize(
    "raw, texts",
    [
        ({"body": 5}, ["[body]", "must be a table"]),
        ({}, ["missing section [body]"]),
        ({"body": {"added_mass": 5}}, ["body.added_mass", "array of tables"]),
        ({"body": {"added_mass": [1.0]}}, ["body.added_mass", "array of tables"]),
    ],
)
def test_malformed_mappings_refused(vehicle_raw, raw, texts):
    if raw and isinstance(raw["body"], dict):  # a valid body apart from its added masses
        raw = {**vehicle_raw, "body": {**vehicle_raw["body"], **raw["body"]}}
    with pytest.raises(ParamError) as info:
        P.from_dict(raw, "x.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("x.toml: ")
    for text in texts:
        assert text in msg


@pytest.mark.parametrize(
    "changes, texts",
    [
        ({"body.mass_kg": True}, ["body.mass_kg", "True", "not a number"]),
        ({"tire.eta_r": 0.0}, ["tire.eta_r", "= 0 ", "(0, 1]"]),
        ({"ground.phi_deg": 60.0}, ["ground.phi_deg", "= 60 ", "[0, 60) deg"]),
        ({"ground.phi_deg": math.inf}, ["ground.phi_deg", "inf", "not finite"]),
        ({"ground.type": "sand"}, ["ground.type", "'sand'", "'hard'", "'bekker'"]),
        ({"driveline.centre": 1.0}, ["driveline.centre", "1.0", "'rigid'"]),
    ],
)
def test_more_refusals(tmp_vehicle, changes, texts):
    path = tmp_vehicle(changes)
    with pytest.raises(ParamError) as info:
        P.load_vehicle(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    for text in texts:
        assert text in msg, f"{text!r} not in {msg!r}"


def test_bekker_fields_accepted_on_bekker_ground(tmp_vehicle):
    p = P.load_vehicle(tmp_vehicle({"ground.type": "bekker", "ground.n": 0.79, "ground.k_c_N_per_m_n1": 102e3,
                                    "ground.k_phi_N_per_m_n2": 5301e3}))
    assert p.ground.type == "bekker"
    assert (float(p.ground.n), float(p.ground.k_c_N_per_m_n1), float(p.ground.k_phi_N_per_m_n2)) == (0.79, 102e3, 5301e3)


def test_range_bounds_are_inclusive_where_closed(tmp_vehicle):
    """Closed ends are accepted (eta_r = 1, gear_efficiency = 0.5); open ends refused (tested above)."""
    p = P.load_vehicle(tmp_vehicle({"tire.eta_r": 1.0, "driveline.gear_efficiency": 0.5}))
    assert float(p.tire.eta_r) == 1.0 and float(p.driveline.gear_efficiency) == 0.5


# --- overrides ------------------------------------------------------------------------------------


def test_parse_override_number():
    assert P.parse_override("body.cog_x_m=1.2") == ("body.cog_x_m", 1.2)
    assert P.parse_override(" body.cog_x_m = 1.2 ") == ("body.cog_x_m", 1.2)
    assert P.parse_override("tire.p_i_Pa=4.0e5") == ("tire.p_i_Pa", 4.0e5)


def test_parse_override_strings():
    assert P.parse_override('ground.type="bekker"') == ("ground.type", "bekker")
    assert P.parse_override("ground.type='bekker'") == ("ground.type", "bekker")
    assert P.parse_override("ground.type=bekker") == ("ground.type", "bekker")  # bare word: a string


def test_apply_overrides_and_load(vehicle_path, vehicle_raw):
    raw = P.read_toml(vehicle_path)
    new = P.apply_overrides(raw, [P.parse_override("body.cog_x_m=1.2"), P.parse_override('ground.type="bekker"')])
    assert raw == vehicle_raw  # the input mapping is not modified
    assert new["body"]["cog_x_m"] == 1.2 and new["ground"]["type"] == "bekker"
    p = P.load_vehicle(vehicle_path, [P.parse_override("body.cog_x_m=1.2"), P.parse_override('ground.type="bekker"')])
    assert float(p.body.cog_x_m) == 1.2
    assert p.ground.type == "bekker"
    assert float(p.ground.n) == P.SCHEMA["ground"]["n"].default
    assert float(p.tire.r0_m) == vehicle_raw["tire"]["r0_m"]


@pytest.mark.parametrize("text", ["body.cog_x_m", "cog_x_m=1.2", "body.cog.x_m=1.2", "=1.2", "tyre.r0_m=0.5"])
def test_bad_override_syntax_refused(text):
    with pytest.raises(ParamError) as info:
        P.apply_overrides({}, [P.parse_override(text)])
    err = info.value
    assert err.argument == "overrides" and str(err) == f"overrides {err.detail}"
    # The library names its argument; the CLI prints `--set <detail>`, one line.
    assert "\n" not in err.detail and ("expected section.field" in err.detail or "unknown section" in err.detail)


@pytest.mark.parametrize(
    "text, texts",
    [
        ("body.nope=1", ["body.nope", "unknown field"]),
        ("body.cog_x_m=3.5", ["body.cog_x_m", "= 3.5 ", "wheelbase"]),
        ("body.cog_x_m=1.2.3", ["body.cog_x_m", "'1.2.3'", "not a number"]),
        ("ground.type=sand", ["ground.type", "'sand'"]),
    ],
)
def test_overrides_are_validated_like_the_file(vehicle_path, text, texts):
    with pytest.raises(ParamError) as info:
        P.load_vehicle(vehicle_path, [P.parse_override(text)])
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{vehicle_path}: ")
    for t in texts:
        assert t in msg, f"{t!r} not in {msg!r}"


# --- one declaration per field ---------------------------------------------------------------------


def test_schema_is_read_off_the_field_declarations():
    """Every leaf of every section has its Spec on the dataclass field; the added masses form
    [[body.added_mass]]; static fields are the CHOICES, with their first option the default."""
    for section, cls in P.SECTIONS.items():
        for f in dataclasses.fields(cls):
            if (section, f.name) in STATIC:
                assert f.default == P.CHOICES[(section, f.name)][0] and f.name not in P.SCHEMA[section]
            elif f.name in P.ADDED.values():
                key = next(k for k, v in P.ADDED.items() if v == f.name)
                assert P.SCHEMA["body.added_mass"][key] is f.metadata["spec"] and section == "body"
            else:
                assert P.SCHEMA[section][f.name] is f.metadata["spec"]
                assert f.name in (cls.__doc__ or ""), f"{section}.{f.name} missing from the docstring"
    assert list(P.SCHEMA["body.added_mass"]) == ["mass_kg", "x_m", "y_m", "h_m"]
    assert P.BEKKER_ONLY == ("n", "k_c_N_per_m_n1", "k_phi_N_per_m_n2")


def test_added_masses_pad_and_stack(ref):
    block = {"mass_kg": 600.0, "x_m": 2.6, "y_m": 0.0, "h_m": 1.2}
    one = P.with_added_masses(ref, [block], 2)
    np.testing.assert_array_equal(np.asarray(one.body.added_mass_kg), [600.0, 0.0])
    assert one.body.added_x_m.dtype == ref.body.mass_kg.dtype
    assert P.added_masses(one) == [block]  # the 0 kg padding is not a mass of the vehicle
    assert P.added_masses(ref) == []
    batch = P.stack([one, P.with_added_masses(ref, [], 2)])
    assert batch.body.added_mass_kg.shape == (2, 2) and batch.body.mass_kg.shape == (2,)
    assert batch.ground.type == ref.ground.type
    with pytest.raises(ValueError):
        P.with_added_masses(ref, [block, block], 1)

