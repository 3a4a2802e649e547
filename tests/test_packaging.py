"""The install and test scripts, and the package metadata: what a first-time user meets before any code runs."""

from __future__ import annotations

import re
import tomllib

from conftest import REPO


def test_license_is_an_spdx_string_and_pooch_is_a_dependency():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert meta["project"]["license"] == "MIT"  # a table is deprecated: setuptools warned on every install
    assert any(
        re.match(r"setuptools>=(\d+)", r) and int(re.match(r"setuptools>=(\d+)", r)[1]) >= 77
        for r in meta["build-system"]["requires"]
    )  # 77: the first to read the SPDX form
    assert any(d.startswith("pooch") for d in meta["project"]["dependencies"])
    assert "data/*.txt" in meta["tool"]["setuptools"]["package-data"]["fastvg"]  # the hash registries


def test_every_setup_step_checks_for_root_and_says_before_installing():
    for step in sorted((REPO / "scripts" / "setup.d").glob("*.sh")):
        text = step.read_text()
        if "apt-get" not in text:
            continue
        assert "id -u" in text, f"{step.name}: no root check before apt-get"
        install = text.index("apt-get -o DPkg::Lock::Timeout=600 install")
        assert re.search(r'echo "[^"]*installing', text[:install]), f"{step.name} installs without saying so"


def test_test_script_says_it_installs_system_packages_and_can_skip_them():
    text = (REPO / "scripts" / "test.sh").read_text()
    loop = text.index("for step in scripts/setup.d")
    assert "system-wide" in text[:loop] and "FASTVG_SYSTEM_PACKAGES" in text[:loop]
