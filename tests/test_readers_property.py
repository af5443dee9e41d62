"""Property tests of the readers (docs/model.md section 8.1): random mutations of the shipped files (bytes
inserted, replaced or deleted, lines dropped or repeated, numbers swapped for hard ones) fed to the
vehicle TOML reader, the dataset reader (dataset.toml and the CSV logs) and the fit.json reader give a
clean refusal (a ParamError of one line) or a valid result, never another exception. At least 2000
examples per reader (TDYN_PROPERTY_EXAMPLES raises it); the examples are derandomised, so CI sees the
same ones every run.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bad_inputs as corpus
from conftest import ROOT
from tdyn.identify import dataset, fit_file, report
from tdyn import reading
from tdyn.params import ParamError, validate

EXAMPLES = max(2000, int(os.environ.get("TDYN_PROPERTY_EXAMPLES", "0")))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])
TOKENS = [b"", b"\x00", b"\xef\xbb\xbf", b"\xff", b"\xe9", b";", b",", b"\n", b"\r", b"\t", b" ", b"=", b'"', b"'",
          b"[", b"]", b"[[", b"]]", b"{", b"}", b"#", b".", b"..", b"nan", b"inf", b"-inf", b"-", b"0", b"-0", b"1e400",
          b"1e-400", b"9" * 400, b"9" * 5000, b"true", b"1_000", b"0x10", b"\\u0000", b"[body]", b"[[run]]", b"time_s",
          b"front_axle_torque_Nm", b"\xff\xfe", b"1979-05-27", b"[1, 2]", b"{a = 1}", b"\"\"\"", b"1,5"]
NUMBER = re.compile(rb"-?\d+(\.\d+)?(e[-+]?\d+)?")
KINDS = ("insert", "replace", "delete", "drop_line", "repeat_line", "number")
# Hypothesis draws a seed per example and the mutations follow from it (mutations(seed)): one integer a
# draw keeps 2000 examples a reader within seconds; a failure reports the seed that reproduces it.
SEED = st.integers(0, 2**32 - 1)


def mutations(seed: int) -> list:
    """One to four (kind, where in [0, 1], token, length) of a seed: a token of TOKENS or random bytes."""
    rng = random.Random(seed)
    return [(rng.choice(KINDS), rng.random(),
             rng.choice(TOKENS) if rng.random() < 0.8 else rng.randbytes(rng.randint(1, 6)), rng.randint(1, 40))
            for _ in range(rng.randint(1, 4))]


def mutate(data: bytes, changes: list) -> bytes:
    """data with each (kind, where in [0, 1], token, length) of changes applied in turn."""
    for kind, where, token, length in changes:
        i = int(where * len(data))
        lines = data.split(b"\n")
        j = min(int(where * len(lines)), len(lines) - 1)
        if kind == "insert":
            data = data[:i] + token + data[i:]
        elif kind == "replace":
            data = data[:i] + token + data[i + length:]
        elif kind == "delete":
            data = data[:i] + data[i + length:]
        elif kind == "drop_line":
            data = b"\n".join(lines[:j] + lines[j + 1:])
        elif kind == "repeat_line":
            data = b"\n".join(lines[:j + 1] + lines[j:])
        else:
            numbers = list(NUMBER.finditer(data))
            if numbers:
                m = numbers[int(where * len(numbers)) % len(numbers)]
                data = data[:m.start()] + token + data[m.end():]
    return data


def clean_or_valid(call):
    """call()'s value, or None after a clean refusal: a ParamError of one non-empty line."""
    try:
        return call()
    except ParamError as err:
        msg = str(err)
        assert msg.strip() and "\n" not in msg and "Traceback" not in msg, msg
        return None


@pytest.fixture(scope="module")
def folder():
    """A scratch folder for the dataset examples, in memory where the system has one (a file write there
    takes microseconds, on disk milliseconds): tiny/ (tests/data/good_tiny) and its vehicle in data/."""
    root = Path(tempfile.mkdtemp(prefix="tdyn-mutations-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None))
    shutil.copytree(ROOT / "data" / "ewh35", root / "data" / "ewh35")
    shutil.copytree(corpus.GOOD, root / "tiny")
    (root / "tiny" / "dataset.toml").write_text(corpus.TINY_TOML)
    yield root
    shutil.rmtree(root)


VEHICLES = [(ROOT / "data/ewh35" / name).read_bytes() for name in ("vehicle.toml", "vehicle-sand.toml")]


@SETTINGS
@given(st.sampled_from(VEHICLES), SEED)
def test_vehicle_reader(original, seed):
    """load_vehicle's reading and checking of the bytes of a file (the last step, making the arrays,
    needs no input checks)."""
    data = mutate(original, mutations(seed))
    checked = clean_or_valid(lambda: validate(reading.loads_toml(reading.decode(data, "v.toml"), "v.toml"), "v.toml"))
    if checked is not None:  # valid: every value finite, inside its range
        assert all(math.isfinite(v) for table in checked.values() if isinstance(table, dict)
                   for v in table.values() if isinstance(v, float))


def _check_dataset(ds) -> None:
    for run in ds.runs:
        assert run.time_s.size >= 2 and np.all(np.diff(run.time_s) > 0) and run.time_s[0] >= 0
        for v in run.channels.values():
            assert v.shape == run.time_s.shape and np.all(np.isfinite(v))


TINY_FILES = ["dataset.toml", "straight.csv", "fws-6.6m.csv"]


@SETTINGS
@given(st.sampled_from(TINY_FILES), SEED)
def test_dataset_and_csv_reader(folder, name, seed):
    path = folder / "tiny" / name
    original = (corpus.GOOD / name).read_bytes() if name != "dataset.toml" else corpus.TINY_TOML.encode()
    path.write_bytes(mutate(original, mutations(seed)))
    try:
        ds = clean_or_valid(lambda: dataset.load(folder / "tiny"))
    finally:
        path.write_bytes(original)
    if ds is not None:
        _check_dataset(ds)


@SETTINGS
@given(SEED)
def test_csv_reader_alone(seed):
    """The CSV reader on mutated logs, header and rows returned as the file has them."""
    data = mutate(corpus.STRAIGHT.encode(), mutations(seed))
    result = clean_or_valid(lambda: reading.parse_csv(reading.decode(data, "log.csv"), "log.csv"))
    if result is not None:
        header, body = result
        assert header and body and all(len(r) == len(header) for r in body) and len(set(header)) == len(header)


FIT = json.dumps(corpus.FIT_OK, indent=1).encode()


@SETTINGS
@given(SEED)
def test_fit_json_reader(seed):
    """fit.json mutated: refused, or it prints as tdyn report's table."""
    data = mutate(FIT, mutations(seed))
    fit = clean_or_valid(lambda: fit_file.check_fit(reading.loads_json(reading.decode(data, "fit.json"), "fit.json"),
                                                    "fit.json"))
    if fit is not None:
        assert report.summary_table(fit)
