"""The highway-env boundary: only `glk_env/sim/highway_env/` touches highway-env's insides.

The rule (docs/scene_source.md, CONTRIBUTING.md): code in glk_env/, agents/, experiments/ and
benchmarks/ reaches highway-env through `glk_env.sim.highway_env` or its public face only:
`gymnasium.make("<registered id>")`, a bare `import highway_env` (it registers the ids), an
env's `config` dict and `default_config()`. The check reads the code (Python's `ast`, so
docstrings and comments may name anything) and flags:

- an import of a highway-env submodule or of a name from it (`from highway_env.x import y`,
  `import highway_env.x`, `from highway_env import y`), or an attribute of a bare
  `import highway_env` (`highway_env.envs`), or `import_module("highway_env.x")`;
- an env's or a road's live objects: the attributes `road`, `vehicle`, `controlled_vehicles`,
  `observation_type`, `action_type`, `viewer`, `sim_surface`, `PERCEPTION_DISTANCE`,
  `close_objects_to`, and `road.vehicles` / `road.objects` / `road.network` of a local `road`,
  read directly or by `getattr`/`hasattr`/`setattr`/`delattr` with the name as a string; on
  `self` they are a class's own attributes (the replay env keeps highway-env's face with its
  own `observation_type` and `action_type`) and allowed;
- highway-env's classes by name (`IDMVehicle`, `RoadNetwork`, `IntersectionEnv`, ...).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("glk_env", "agents", "experiments", "benchmarks")
ADAPTER = "glk_env/sim/highway_env/"

INTERNAL_ATTRS = frozenset({
    "road", "vehicle", "controlled_vehicles", "observation_type", "action_type", "viewer",
    "sim_surface", "PERCEPTION_DISTANCE", "close_objects_to",
})
ROAD_ATTRS = frozenset({"vehicles", "objects", "network"})
HIGHWAY_CLASSES = frozenset({
    "IDMVehicle", "LinearVehicle", "ControlledVehicle", "MDPVehicle", "RoadObject",
    "Road", "RoadNetwork", "RegulatedRoad", "AbstractLane", "StraightLane", "CircularLane",
    "SineLane", "PolyLane", "AbstractEnv", "IntersectionEnv", "HighwayEnv",
    "KinematicObservation", "EnvViewer", "WorldSurface",
})
_ATTR_CALLS = frozenset({"getattr", "hasattr", "setattr", "delattr"})


def _is_self(node: ast.expr) -> bool:
    return isinstance(node, ast.Name) and node.id == "self"


def _is_highway(module: str | None) -> bool:
    return module is not None and (module == "highway_env" or module.startswith("highway_env."))


class _Finder(ast.NodeVisitor):
    """Collects `(line, what)` for every highway-env internal access in one module."""

    def __init__(self) -> None:
        self.hits: list[tuple[int, str]] = []
        self.bare: set[str] = set()  # names bound by a bare `import highway_env`

    def _hit(self, node: ast.AST, what: str) -> None:
        self.hits.append((getattr(node, "lineno", 0), what))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name == "highway_env":
                self.bare.add(alias.asname or "highway_env")
            elif _is_highway(alias.name):
                self._hit(node, f"import {alias.name}")

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level == 0 and _is_highway(node.module):
            self._hit(node, f"from {node.module} import ...")

    def visit_Attribute(self, node: ast.Attribute) -> None:
        value = node.value
        if node.attr in INTERNAL_ATTRS and not _is_self(value):
            self._hit(node, f".{node.attr}")
        elif node.attr in ROAD_ATTRS and isinstance(value, ast.Name) and value.id == "road":
            self._hit(node, f"road.{node.attr}")
        elif node.attr in HIGHWAY_CLASSES:
            self._hit(node, node.attr)
        if isinstance(value, ast.Name) and value.id in self.bare:
            self._hit(node, f"{value.id}.{node.attr}")
        self.generic_visit(node)

    def visit_Name(self, node: ast.Name) -> None:
        if node.id in HIGHWAY_CLASSES:
            self._hit(node, node.id)

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        name = func.id if isinstance(func, ast.Name) else getattr(func, "attr", None)
        args = node.args
        if (name in _ATTR_CALLS and len(args) >= 2 and not _is_self(args[0])
                and isinstance(args[1], ast.Constant) and args[1].value in INTERNAL_ATTRS):
            self._hit(node, f"{name}(..., {args[1].value!r})")
        if name in ("import_module", "__import__") and args and isinstance(
                args[0], ast.Constant) and isinstance(args[0].value, str) and _is_highway(
                args[0].value) and args[0].value != "highway_env":
            self._hit(node, f"{name}({args[0].value!r})")
        self.generic_visit(node)


def internal_access(source: str) -> list[tuple[int, str]]:
    """`(line, what)` of each highway-env internal access in Python `source`."""
    finder = _Finder()
    finder.visit(ast.parse(source))
    return sorted(finder.hits)


def scan() -> dict[str, list[tuple[int, str]]]:
    """Module path (relative to the repository) -> its internal accesses, modules with any."""
    out: dict[str, list[tuple[int, str]]] = {}
    for root in ROOTS:
        for path in sorted((REPO / root).rglob("*.py")):
            hits = internal_access(path.read_text(encoding="utf-8"))
            if hits:
                out[path.relative_to(REPO).as_posix()] = hits
    return out


def test_only_the_adapter_touches_highway_env_internals() -> None:
    found = scan()
    outside = {path: hits for path, hits in found.items() if not path.startswith(ADAPTER)}
    assert not outside, (
        "highway-env internals outside glk_env/sim/highway_env/ (add a small function there "
        f"and call it instead): {outside}"
    )
    # the adapter does read highway-env's insides: the scan sees them (it is not blind)
    inside = {path for path in found if path.startswith(ADAPTER)}
    assert {ADAPTER + f for f in ("lanes.py", "vehicles.py", "observation.py",
                                  "intersection.py")} <= inside


@pytest.mark.parametrize(
    ("snippet", "what"),
    [
        ("from highway_env.vehicle.behavior import IDMVehicle", "from highway_env.vehicle"),
        ("import highway_env.envs", "import highway_env.envs"),
        ("from highway_env import utils", "from highway_env import"),
        ("import highway_env\nx = highway_env.envs.IntersectionEnv", "highway_env.envs"),
        ("import highway_env as he\nx = he.register_highway_envs", "he.register_highway_envs"),
        ("importlib.import_module('highway_env.road.lane')", "import_module("),
        ("n = len(env.unwrapped.road.vehicles)", ".road"),
        ("road = base_road\nroad.vehicles.append(v)", "road.vehicles"),
        ("road.network.get_lane(index)", "road.network"),
        ("crashed = env.unwrapped.vehicle.crashed", ".vehicle"),
        ("env.controlled_vehicles = []", ".controlled_vehicles"),
        ("obs = base.observation_type.observe()", ".observation_type"),
        ("idle = env.unwrapped.action_type.actions_indexes", ".action_type"),
        ("s = env.viewer.sim_surface", ".viewer"),
        ("features = getattr(env.unwrapped, 'observation_type', None)", "getattr(..., "),
        ("ok = hasattr(base, 'road')", "hasattr(..., 'road')"),
        ("new = IDMVehicle.create_from(old)", "IDMVehicle"),
        ("net = RoadNetwork()", "RoadNetwork"),
    ],
)
def test_each_internal_access_is_flagged(snippet: str, what: str) -> None:
    hits = internal_access(snippet)
    assert hits, f"not flagged: {snippet!r}"
    assert any(what in w for _, w in hits), hits


@pytest.mark.parametrize(
    "snippet",
    [
        "import highway_env  # noqa: F401  (registers the ids)",
        "env = gymnasium.make('highway-fast-v0', config={'duration': 5})",
        "cfg = env.unwrapped.config['policy_frequency']",
        "self.observation_type = KinematicsObservation(cfg, rng)",
        "obs = self.observation_type.observe(scene, lanes)",
        "hw.road_vehicles(env)",
        "k = int(wrapper.vehicles)",
        "from glk_env.envs.road import RoadCheck",
        '"""Reads env.unwrapped.road.vehicles and IDMVehicle (a docstring names anything)."""',
        "# from highway_env.vehicle.behavior import IDMVehicle",
    ],
)
def test_the_public_face_is_allowed(snippet: str) -> None:
    assert internal_access(snippet) == []


if __name__ == "__main__":  # `python tests/test_highway_boundary.py`: what the scan sees
    for module, accesses in scan().items():
        print(f"{module}: {len(accesses)} highway-env internal accesses")
