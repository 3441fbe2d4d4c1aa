"""The floors of the house (docs/architecture.md), read from the code's own imports.

Every ``import`` of the product, at module level or inside a function, is an arrow from one
module to another. A floor imports only from floors below it; nodes never import each other;
and no module reaches itself through its imports (a circle, even one hidden in a function, makes
two modules one). On the top floor, a room imports only from the rooms below it; and no module
of the product is over 800 lines.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# floor of each top-level package: a package may import its own floor's package and lower floors
FLOORS = {
    "formation_core": 1,  # the laws: numpy only
    "batch_engine": 2,  # the compiled batch engine, above the laws
    "swarm_ros": 2,  # glue: messages, QoS, topics, parameters, DDS environment
    "sim_robot": 3, "leader_controller": 3, "observer_node": 3, "follower_node": 3,
    "safety_filter": 3,  # nodes: each over its laws, none over another
    "bringup_scripts": 4,  # bringup and tools
}
NODES = {name for name, floor in FLOORS.items() if floor == 3}
# the rooms of the top floor, bringup_scripts/<room>/ (testing is the pytest plugin's module): a
# room imports only from its own room and the rooms below it
ROOMS = {"bags": 1, "bringup": 2, "report": 3, "testing": 4, "bench": 5, "cli": 6}
MAX_LINES = 800  # no module of the product is longer: past it, split it into cohesive modules
# what the laws may import besides themselves and the standard library
LAW_DEPENDENCIES = {"numpy"}


def _modules() -> dict[str, Path]:
    found = {}
    for package in FLOORS:
        root = REPO / package
        if not root.is_dir():
            continue
        for path in sorted(root.rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            found[name] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Every module ``name`` imports (absolute names), wherever the import statement is."""
    tree = ast.parse(path.read_text(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            # `from pkg import module` imports the module pkg.module where there is one
            out.update(f"{base}.{alias.name}" for alias in node.names
                       if f"{base}.{alias.name}" in MODULES)
    return out


# an arrow to one's own package (its __init__) is implied by Python, and no arrow of design
GRAPH = {name: {m for m in _imports(name, path)
                if m in MODULES and m != name and not name.startswith(m + ".")}
         for name, path in MODULES.items()}


def _floor(module: str) -> int:
    return FLOORS[module.split(".")[0]]


def test_the_house_is_read() -> None:
    assert {"formation_core.leader", "swarm_ros.convert",
            "bringup_scripts.bringup.supervisor"} <= set(MODULES)
    assert "formation_core.leader" in GRAPH["leader_controller.node"]


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_arrow_goes_up_a_floor_or_between_nodes(module: str) -> None:
    up = sorted(m for m in GRAPH[module] if _floor(m) > _floor(module))
    assert not up, f"{module} (floor {_floor(module)}) imports a higher floor: {up}"
    own = module.split(".")[0]
    if own in NODES:
        others = sorted(m for m in GRAPH[module] if m.split(".")[0] in NODES - {own})
        assert not others, f"node {module} imports another node: {others}"
    if _floor(module) == 2:  # the two packages of floor 2 are side by side, not stacked
        beside = sorted(m for m in GRAPH[module] if _floor(m) == 2 and m.split(".")[0] != own)
        assert not beside, f"{module} imports {beside}"


def _room(module: str) -> str:
    return module.split(".")[1]


TOP_FLOOR = sorted(m for m in MODULES if m.startswith("bringup_scripts."))


def test_every_module_of_the_top_floor_is_in_a_room() -> None:
    assert {"bringup_scripts.bags.writer", "bringup_scripts.cli.run"} <= set(TOP_FLOOR)
    assert not [m for m in TOP_FLOOR if _room(m) not in ROOMS], "a module outside the rooms"


@pytest.mark.parametrize("module", TOP_FLOOR)
def test_no_arrow_goes_up_a_room(module: str) -> None:
    up = sorted(m for m in GRAPH[module]
                if m.startswith("bringup_scripts.") and ROOMS[_room(m)] > ROOMS[_room(module)])
    assert not up, f"{module} (room {_room(module)}) imports a higher room: {up}"


def test_no_module_of_the_product_is_over_800_lines() -> None:
    long = {name: n for name, path in MODULES.items()
            if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert not long, f"over {MAX_LINES} lines, to split: {long}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m.startswith("formation_core")))
def test_the_laws_import_numpy_and_the_standard_library_only(module: str) -> None:
    import sys

    outside = sorted(m for m in _imports(module, MODULES[module])
                     if m.split(".")[0] not in {"formation_core", *LAW_DEPENDENCIES}
                     and m.split(".")[0] not in sys.stdlib_module_names and m != "__future__")
    assert not outside, f"the law module {module} imports {outside}"
    io = {"subprocess", "ctypes", "socket", "shutil", "tempfile", "rclpy"}
    assert not sorted(m for m in _imports(module, MODULES[module]) if m.split(".")[0] in io), \
        f"{module} does process, file or network I/O"


def test_no_module_reaches_itself_through_its_imports() -> None:
    """Tarjan's strongly connected components of the import graph: each must be one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


# the pieces of a step: a runner (node, model, batch, compiled engine) takes them through
# formation_core.steps only, so that each step exists once
STEP_PIECES = {"leader_law", "follower_law", "update_slip_estimate", "observer_step",
               "initial_estimate", "compensated_twist", "tracking_error"}
RUNNERS = sorted(m for m in MODULES
                 if m.split(".")[0] in NODES | {"batch_engine"}
                 or m in {"formation_core.swarm_model", "formation_core.batch", "formation_core.tick"})


def _names_imported(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    return {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
            for alias in node.names}


def test_the_runners_are_read() -> None:
    assert {"leader_controller.node", "follower_node.node", "observer_node.node",
            "formation_core.swarm_model", "formation_core.batch", "formation_core.tick",
            "batch_engine.kernel"} <= set(RUNNERS)


@pytest.mark.parametrize("module", RUNNERS)
def test_a_runner_takes_each_step_whole(module: str) -> None:
    """No node, model or batch evaluates a law, compensates or adapts by itself: it calls the
    step of formation_core.steps, where the dead zone, the horizon and the projection live."""
    pieces = sorted(_names_imported(MODULES[module]) & STEP_PIECES)
    assert not pieces, f"{module} imports {pieces}: call formation_core.steps instead"


VENDOR = REPO / "tests" / "vendor"  # third-party sources the tests run (README.md in each)
# the only product module that imports launch or launch_ros, inside its functions: a Jazzy
# install has them; the tests run it with tests/vendor's (tests/test_launch_real.py)
LAUNCH_USERS = {"bringup_scripts.bringup.launch"}


def test_the_vendored_sources_are_not_product_code() -> None:
    import tomllib

    vendored = {p.name for p in VENDOR.iterdir() if p.is_dir()}
    assert vendored == {"launch", "launch_ros"}
    for name in vendored:
        assert {"LICENSE", "README.md"} <= {p.name for p in (VENDOR / name).iterdir()}, name
    packaged = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert not {p.split(".")[0] for p in packaged} & (vendored | {"tests", "vendor"})
    assert not [m for m, path in MODULES.items() if path.is_relative_to(REPO / "tests")]
    reaching = {m: sorted(i for i in _imports(m, path) if i.split(".")[0] in
                          vendored | {"tests", "vendor", "conftest"})
                for m, path in MODULES.items()}
    users = {m for m, names in reaching.items() if names}
    assert users <= LAUNCH_USERS, {m: reaching[m] for m in users - LAUNCH_USERS}
