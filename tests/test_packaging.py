"""Packaging: the identification code installs as tdyn.identify, beside PyPI's `identify`.

PyPI's `identify` distribution (file-type identification, a dependency of pre-commit) owns the
top-level module name `identify`. tdyn ships its identification code from the top-level identify/
folder under the name tdyn.identify (pyproject.toml, package-dir), so installing both leaves both
importable. The test installs both distributions, without dependencies, into one target folder and
imports each from there in a fresh interpreter (the test venv supplies jax and numpy).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import ROOT

PYPI_IDENTIFY = "identify==2.6.1"


def _pip(*args, cwd):
    return subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True, cwd=cwd, timeout=600)


def test_tdyn_and_pypi_identify_install_side_by_side(tmp_path):
    target = tmp_path / "site"
    fetched = _pip("download", "--no-deps", "--dest", str(tmp_path / "wheels"), PYPI_IDENTIFY, cwd=tmp_path)
    if fetched.returncode != 0:
        pytest.skip(f"PyPI not reachable for {PYPI_IDENTIFY}: {fetched.stderr.strip().splitlines()[-1:]}")
    wheel = next((tmp_path / "wheels").iterdir())
    done = _pip("install", "--no-deps", "--target", str(target), str(wheel), str(ROOT),
                cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert not (target / "tdyn" / "identify" / "__init__.py").is_symlink()
    probe = (
        "import identify.identify as pypi, tdyn, tdyn.identify as ours, pathlib;"
        "print(pypi.tags_from_filename('a.py'));"
        "print(pathlib.Path(tdyn.__file__).parent.parent, pathlib.Path(ours.__file__).parent.name);"
        "print(ours.fit.__module__)"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, env=env,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    tags, where, module = out.stdout.splitlines()
    assert "python" in tags
    assert where == f"{target} identify"
    assert module == "tdyn.identify.job"


@pytest.mark.parametrize("given, expected", [
    ("", "--xla_cpu_use_fusion_emitters=false"),
    ("--xla_cpu_use_fusion_emitters=true", "--xla_cpu_use_fusion_emitters=true"),
    ("--xla_force_host_platform_device_count=2",
     "--xla_force_host_platform_device_count=2 --xla_cpu_use_fusion_emitters=false"),
])
def test_import_asks_for_the_classic_cpu_emitters_unless_xla_flags_names_the_flag(given, expected):
    """On jaxlib 0.10 `import tdyn` adds the flag (docs/model.md section 5) and leaves one the user set
    alone; on other releases it adds nothing (XLA aborts on a flag it does not know). The process then
    computes, so XLA accepted the flags."""
    import jaxlib.version

    code = "import os, tdyn, jax; jax.numpy.ones(1).block_until_ready(); print(os.environ['XLA_FLAGS'])"
    done = subprocess.run([sys.executable, "-c", code], env={**os.environ, "XLA_FLAGS": given}, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    on_010 = jaxlib.version.__version__.split(".")[:2] == ["0", "10"]
    assert done.stdout.strip() == (expected if on_010 else given)
