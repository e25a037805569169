"""Project rules a reader relies on: imports point one way and in no circle, modules load what
they use at their top, pymunk's internals have one door, the world does not use the model, and
the code is lint-clean."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("estimation", "caster_env", "agents", "train")
# estimation <- caster_env <- agents <- train (docs/design.md, "Layers")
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


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for pkg in PACKAGES for p in source_files(pkg)}


def our_imports(path: Path) -> set[str]:
    """The modules of ours a file imports, anywhere in it: ``from pkg import sub`` counts as
    ``pkg.sub`` when that is a module (a package's own ``__init__`` is not an edge to it)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            subs = {f"{node.module}.{a.name}" for a in node.names} & MODULES.keys()
            found.update(subs or {node.module})
    return found & MODULES.keys() - {module_name(path)}


def test_no_module_imports_itself_in_a_circle():
    """Within a package (and so across them): a cycle hidden by lazy imports is a cycle too."""
    graph = {name: our_imports(path) for name, path in MODULES.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(name: str, path: list[str]) -> None:
        state[name] = 1
        for other in sorted(graph[name]):
            assert state.get(other) != 1, f"import cycle: {' -> '.join([*path, name, other])}"
            if other not in state:
                visit(other, [*path, name])
        state[name] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [])


# Imports inside functions, where a top-level one would load a heavy library for nothing.
LAZY = {
    # each command loads its library (numpy, gymnasium, pymunk, torch) only when it runs, so
    # that building the parser (--help) stays instant
    **{f"train/commands/{p.name}": None for p in (ROOT / "train" / "commands").glob("*.py")},
    "agents/registry.py": {"stable_baselines3"},  # torch only when a policy is loaded
    "caster_env/env.py": {"caster_env"},  # caster_env.rendering (pygame) only when rendering
    "caster_env/vector.py": {"caster_env"},  # the same
    "estimation/calibrate.py": {"matplotlib"},  # only when a plot is asked for
    "train/bench/online.py": {"matplotlib"},  # only when a plot is asked for
    "train/bench/env.py": {"agents", "stable_baselines3"},  # torch, SB3: the PPO measurement
}


def test_modules_import_at_their_top_unless_it_keeps_a_start_fast():
    for pkg in PACKAGES:
        for path in source_files(pkg):
            rel = path.relative_to(ROOT).as_posix()
            tree = ast.parse(path.read_text(), filename=str(path))
            lazy = set()
            for func in ast.walk(tree):
                if isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    for node in ast.walk(func):
                        if isinstance(node, ast.Import):
                            lazy.update(a.name.split(".")[0] for a in node.names)
                        elif isinstance(node, ast.ImportFrom) and node.module:
                            lazy.add(node.module.split(".")[0])
            if rel in LAZY and LAZY[rel] is None:
                continue
            assert lazy <= (LAZY.get(rel) or set()), f"{rel} imports {sorted(lazy)} in a function"


def test_only_the_world_imports_pymunk_and_only_its_adapter_its_internals():
    users = [p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in source_files(pkg)
             if "pymunk" in imports_of(p)]
    assert users == ["caster_env/chipmunk.py", "caster_env/physics.py"]
    private = ("_chipmunk", "_space", "_constraint", "_float_arr", "_int_arr", "batch")
    for path in source_files("caster_env"):
        if path.name == "chipmunk.py":
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith(("pymunk._", "pymunk.batch")), path.name
            if isinstance(node, ast.Attribute) and node.attr in private:
                assert not (isinstance(node.value, ast.Name) and node.value.id == "pymunk"), \
                    f"{path.name}: pymunk.{node.attr}"
                own = isinstance(node.value, ast.Name) and node.value.id == "self"
                assert own or node.attr not in ("_space", "_constraint"), \
                    f"{path.name}: .{node.attr} of a pymunk object"


def test_the_world_does_not_use_the_kinematic_model():
    """The world is the "real" system: it may take the caster dimensions, never eq. (2)."""
    for name in ("physics.py", "world_spec.py", "contacts.py", "chipmunk.py"):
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
                    "wrap_angle_float",
                }, name
            if (
                isinstance(node, ast.ImportFrom)
                and node.module
                and node.module.startswith("estimation")
            ):
                # the caster dimensions and the defaults (numbers), never the model
                imported = node.module if node.module != "estimation" else \
                    ".".join([node.module, *(a.name for a in node.names)])
                assert imported in ("estimation.kinematics", "estimation.defaults"), \
                    f"{name} imports {imported}"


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
