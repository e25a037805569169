"""Project rules a reader relies on: imports point one way, the world does not use the model,
and the code is lint-clean."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("estimation", "caster_env", "agents", "train")
# estimation <- caster_env <- agents <- train (DESIGN.md section 2)
ALLOWED = {
    "estimation": set(),
    "caster_env": {"estimation"},
    "agents": {"estimation", "caster_env"},
    "train": {"estimation", "caster_env", "agents"},
}
FORBIDDEN_THIRD_PARTY = {
    "estimation": {"gymnasium", "pymunk", "pygame", "torch", "stable_baselines3"}
}


def imports_of(path: Path) -> set[str]:
    """Top-level names of every module imported anywhere in the file (lazy imports included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def source_files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_point_one_way(package):
    for path in source_files(package):
        ours = imports_of(path) & set(PACKAGES) - {package}
        assert ours <= ALLOWED[package], f"{path.relative_to(ROOT)} imports {sorted(ours)}"
        banned = imports_of(path) & FORBIDDEN_THIRD_PARTY.get(package, set())
        assert not banned, f"{path.relative_to(ROOT)} imports {sorted(banned)}"


def test_only_the_physics_module_imports_pymunk():
    users = [
        p.relative_to(ROOT).as_posix()
        for pkg in PACKAGES
        for p in source_files(pkg)
        if "pymunk" in imports_of(p)
    ]
    assert users == ["caster_env/physics.py"]


def test_the_world_does_not_use_the_kinematic_model():
    """The world is the "real" system: it may take the caster dimensions, never eq. (2)."""
    for name in ("physics.py", "world_spec.py"):
        path = ROOT / "caster_env" / name
        if not path.exists():
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module == "estimation.kinematics":
                assert {a.name for a in node.names} <= {
                    "CasterGeometry",
                    "FloatArray",
                    "wrap_angle",
                }, name
            if (
                isinstance(node, ast.ImportFrom)
                and node.module
                and node.module.startswith("estimation")
            ):
                assert node.module == "estimation.kinematics", f"{name} imports {node.module}"


@pytest.mark.skipif(
    shutil.which("ruff") is None and sys.prefix == sys.base_prefix, reason="ruff not installed"
)
def test_ruff_is_clean():
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", str(ROOT)], capture_output=True, text=True
    )
    if "No module named ruff" in result.stderr:
        pytest.skip("ruff not installed in this environment")
    assert result.returncode == 0, result.stdout[-3000:]
