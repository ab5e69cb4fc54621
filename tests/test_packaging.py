"""pyproject.toml's ranges against the two version files: constraints.txt (the exact set make
installs) and constraints-lowest.txt (the lowest versions make test-compat installs)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parent.parent
COMPAT = ("torch", "numpy", "transformers", "trl", "stable-baselines3", "gymnasium")


def _declared() -> dict[str, Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    lines = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        lines += extra
    requirements = [Requirement(line) for line in lines]
    return {r.name.lower(): r for r in requirements if not r.name.startswith("r3m")}


def _pins(name: str) -> dict[str, Version]:
    pins = {}
    for line in (ROOT / name).read_text().splitlines():
        match = re.fullmatch(r"([A-Za-z0-9_.\-]+)==(\S+)", line.strip())
        if match:
            pins[match[1].lower().replace("_", "-")] = Version(match[2])
    return pins


def _lower(requirement: Requirement) -> Version:
    bounds = [Version(s.version) for s in requirement.specifier if s.operator == ">="]
    assert len(bounds) == 1, f"{requirement}: one lower bound expected"
    return bounds[0]


def test_lowest_pins_are_the_declared_lower_bounds() -> None:
    declared, lowest = _declared(), _pins("constraints-lowest.txt")
    assert sorted(lowest) == sorted(COMPAT)
    for name, version in lowest.items():
        assert _lower(declared[name]) == version, name


def test_every_declared_range_has_an_upper_bound_and_admits_the_tested_set() -> None:
    declared, tested = _declared(), _pins("constraints.txt")
    for name, requirement in declared.items():
        if name != "torch":  # GPU users keep the torch build they have
            assert any(s.operator == "<" for s in requirement.specifier), name
        if name in tested:
            assert requirement.specifier.contains(tested[name], prereleases=True), name
    for name, version in _pins("constraints-lowest.txt").items():
        assert declared[name].specifier.contains(version), name


def test_compat_names_a_version_the_registry_does_not_serve(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    pins = tmp_path / "lowest.txt"
    pins.write_text("numpy==0.0.1\n")
    venv = tmp_path / "venv"
    env = {**os.environ, "COMPAT_LOWEST": str(pins), "COMPAT_VENV": str(venv)}
    result = subprocess.run(
        ["bash", str(ROOT / "scripts" / "test_compat.sh"), sys.executable],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        f"test-compat: the package registry does not serve numpy==0.0.1 ({pins})"
    ]
    assert not venv.exists()
