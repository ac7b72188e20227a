"""The layering that docs/architecture.md states: every import points to the same or a lower
layer, every module has a layer, there is no import circle, and nothing below the application
layer imports the simulated world (``sim/``)."""

import ast
import re
from pathlib import Path

from conftest import ROOT

PACKAGE = ROOT / "safelearn"
DOC = ROOT / "docs" / "architecture.md"


def declared_layers() -> dict[str, int]:
    """module -> layer number, from the table of docs/architecture.md."""
    layers = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"^\| (\d+) \| [^|]+ \| (.+) \|$", line)
        if m:
            for name in re.findall(r"`([\w.]+)`", m.group(2)):
                layers[name] = int(m.group(1))
    return layers


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = [p for p in rel.parts if p != "__init__"]
    return ".".join(parts)


def imports_of(path: Path, source: str | None = None) -> set[str]:
    """Every safelearn module imported by ``path`` (its text, or ``source`` in its place), at
    module level or inside functions."""
    name = module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text() if source is None else source)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module and node.module.startswith("safelearn."):
                target = node.module[len("safelearn."):]
            else:
                continue
            for alias in node.names:  # "from . import app" names a module
                sub = f"{target}.{alias.name}" if target else alias.name
                out.add(sub if (PACKAGE / (sub.replace(".", "/") + ".py")).exists()
                        or (PACKAGE / sub.replace(".", "/")).is_dir() else target)
        elif isinstance(node, ast.Import):
            out |= {a.name[len("safelearn."):] for a in node.names
                    if a.name.startswith("safelearn.")}
    return {m for m in out if m}


def graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) for p in PACKAGE.rglob("*.py")
            if module_name(p)}  # the top package (the public API) imports on first use only


def test_every_module_has_a_layer():
    layers = declared_layers()
    missing = sorted(set(graph()) - set(layers))
    assert not missing, f"modules without a layer in docs/architecture.md: {missing}"
    assert not sorted(set(layers) - set(graph())), "the doc lists modules that do not exist"


def test_every_module_has_its_line():
    """docs/architecture.md says what each module holds, one line per module."""
    text = DOC.read_text()
    section = text[text.index("## What each module holds"):text.index("## Data flow")]
    lines = re.findall(r"^- `([\w.]+)`: \S", section, re.M)
    assert sorted(lines) == sorted(set(lines)), "a module with two lines"
    assert sorted(set(graph()) - set(lines)) == [], "modules without their line"
    assert sorted(set(lines) - set(graph())) == [], "lines of modules that do not exist"


def test_imports_point_down():
    layers = declared_layers()
    bad = [f"{m} (layer {layers[m]}) imports {t} (layer {layers[t]})"
           for m, targets in graph().items() for t in targets
           if t in layers and layers[t] > layers[m]]
    assert not bad, bad


def test_no_import_circle():
    g = graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(g.get(m, ())):
            if t == m or t not in g:
                continue
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack + [t])
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def test_the_walk_sees_imports():
    """The checks above could pass by reading nothing: the walk finds known edges."""
    g = graph()
    assert "robot" in g["deformation"] and "representation" in g["learners.solving"]
    assert "app" in g["cli.learning"] and "records" in g["safety.sampling"]


def sim_leaks(g: dict[str, set[str]], layers: dict[str, int]) -> list[str]:
    """Imports of the simulated world (``sim`` and ``sim.*``) by a module below the
    application layer: the controller must see the world only through the Arm protocol
    (it holds the true drift)."""
    app = layers["app"]
    return [f"{m} imports {t}" for m, targets in sorted(g.items())
            if not (m == "sim" or m.startswith("sim.")) and layers.get(m, app) < app
            for t in sorted(targets) if t == "sim" or t.startswith("sim.")]


def test_nothing_below_the_application_imports_the_simulated_world():
    layers, g = declared_layers(), graph()
    assert not sim_leaks(g, layers)
    assert layers["sim.arm"] < layers["app"] <= layers["operate"], "sim sits under the application"
    users = {m for m, targets in g.items() if not m.startswith("sim")
             and any(t.startswith("sim") for t in targets)}
    assert users and all(layers[m] >= layers["app"] for m in users), users


def test_the_sim_rule_can_fail():
    """Mutation checks: a planner that reached for the true drift, in its source or in the
    graph, is caught (and so is one that imports the package ``sim`` itself)."""
    layers = declared_layers()
    src = (PACKAGE / "planning.py").read_text()
    mutated = graph()
    mutated["planning"] = imports_of(PACKAGE / "planning.py",
                                     src + "\nfrom .sim.arm import SimulatedArm\n")
    assert sim_leaks(mutated, layers) == ["planning imports sim.arm"]
    mutated = graph()
    mutated["safety.monitor"] = mutated["safety.monitor"] | {"sim"}
    assert sim_leaks(mutated, layers) == ["safety.monitor imports sim"]
    mutated = graph()
    mutated["tasks"] = imports_of(PACKAGE / "tasks.py", (PACKAGE / "tasks.py").read_text()
                                  + "\nfrom safelearn.sim import faults\n")
    assert sim_leaks(mutated, layers) == ["tasks imports sim.faults"]
