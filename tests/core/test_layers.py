"""The layers, read from the source with ``ast``: no import cycle, and no import that runs up a layer.

Every import counts, also one inside a function (such an import must not hide a cycle). Layers, lowest
first: the core (``mocaplabel``), the model store (``models_store``), the transports (``services``,
``workers``), the command line (``apps``). The public API of the core is asserted here too.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mocaplabel", "models_store", "services", "workers", "apps")
# what each layer may not import (anything above it)
FORBIDDEN = {
    "mocaplabel": ("apps", "services", "workers", "models_store"),
    "models_store": ("apps", "services", "workers"),
    "services": ("apps",),
    "workers": ("apps",),
}


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if "migrations" in path.parts:
                continue  # Alembic revisions are scripts Alembic loads, not modules of the package
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The modules of ours that module ``name`` imports (``from pkg import sub`` counts as ``pkg.sub``
    when that is a module, else as ``pkg``)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            targets = [f"{module}.{alias.name}" if f"{module}.{alias.name}" in known else module
                       for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # ``import a.b.c`` of a module a.b.c, or its package
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    known = _modules()
    return {name: _imports(name, path, known) for name, path in known.items()}


def test_the_graph_is_read(graph) -> None:
    """The parse sees the edges we know of, so the assertions below are not vacuous."""
    assert "mocaplabel.labelling.options" in graph["mocaplabel.labelling.labeller"]
    assert "mocaplabel.occluded" in graph["mocaplabel.labelling.occlusion"]
    assert "models_store.cache" in graph["workers.label"]
    assert "mocaplabel.labelling" in graph["apps.cli.label"]


def test_no_import_runs_up_a_layer(graph) -> None:
    """A ``__main__`` is a program (``python -m services.rpc`` runs the command line), not a module of its
    layer: it may start anything."""
    bad = sorted((name, dep) for name, deps in graph.items() if not name.endswith("__main__") for dep in deps
                 for layer, above in FORBIDDEN.items()
                 if name.split(".")[0] == layer and dep.split(".")[0] in above)
    assert not bad, bad


def test_no_import_cycles(graph) -> None:
    """Tarjan's strongly connected components: every one must be a single module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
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
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_a_cycle_would_be_found() -> None:
    """The detector on a made-up graph: a -> b -> c -> a is reported, a chain is not."""
    with pytest.raises(AssertionError, match="'a', 'b', 'c'"):
        test_no_import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}})
    test_no_import_cycles({"a": {"b"}, "b": {"c"}, "c": set()})


PUBLIC = {"FrameLabels", "Labeller", "LabellingOptions", "MocapError", "TrainConfig", "Trial", "TrialLabels",
          "load_marker_model", "load_model", "read_trial", "save_model", "train", "write_labelled_c3d"}


def test_public_api() -> None:
    """``mocaplabel`` exports exactly these names (and its version), each the object its module defines."""
    import mocaplabel

    assert set(mocaplabel.__all__) == PUBLIC | {"__version__"}
    from mocaplabel import labelling, model_io, training

    assert mocaplabel.Labeller is labelling.Labeller and mocaplabel.load_model is model_io.load
    assert mocaplabel.save_model is model_io.save and mocaplabel.train is training.train
    for name in PUBLIC:
        assert getattr(mocaplabel, name) is not None
    with pytest.raises(AttributeError):
        mocaplabel.label_many  # noqa: B018 (gone, and a wrong name fails loudly)
    assert importlib.import_module("mocaplabel").__version__
