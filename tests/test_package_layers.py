"""The package layout of :mod:`cavplan`: layers that depend only downward.

Read from the sources (every ``import`` and ``from … import`` of ``cavplan``, also those inside
functions and under ``TYPE_CHECKING``): a package imports only itself and the packages before it
in :data:`LAYERS`, so there is no edge to a higher layer and no cycle between packages; at the top
of the package there are no modules but ``__init__``, ``__main__`` and ``config``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import cavplan

ROOT = Path(cavplan.__file__).resolve().parent

# bottom first; the README's "Package layout" in the same order
LAYERS = (
    "config", "io", "vehicle", "road", "safety", "longitudinal", "risk", "context", "behavior",
    "environment", "planning", "control", "maps", "v2x", "sim", "metrics", "viz", "services",
    "studies", "bench", "cli",
)  # fmt: skip
TOP = ("__init__", "__main__")  # the package itself: may import anything (the entry point)


def _layer(module: str) -> str:
    """``cavplan.a.b`` → ``a``; ``cavplan`` → ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def imports(root: Path = ROOT) -> list[tuple[str, str, str]]:
    """(file relative to root, importing layer, imported layer) of every cavplan import."""
    out = []
    for f in sorted(root.rglob("*.py")):
        rel = f.relative_to(root)
        src = rel.parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
                if node.module == "cavplan":  # from cavplan import x: x is a layer (or a name)
                    names = [f"cavplan.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                if name == "cavplan" or name.startswith("cavplan."):
                    out.append((rel.as_posix(), src, _layer(name)))
    return out


def violations(edges: list[tuple[str, str, str]]) -> list[str]:
    """The edges from a layer to a higher one (or to a module that is no layer)."""
    rank = {name: i for i, name in enumerate(LAYERS)}
    bad = []
    for rel, src, dst in edges:
        if src in TOP or src == dst or dst in ("__init__", "__version__"):
            continue
        if src not in rank or dst not in rank or rank[dst] > rank[src]:
            bad.append(f"{rel}: {src} imports {dst}")
    return bad


def test_no_package_imports_a_higher_layer():
    edges = imports()
    assert len(edges) > 300  # (the reader finds the imports)
    assert violations(edges) == []


def test_the_top_level_holds_only_the_entry_points_and_the_config():
    flat = sorted(f.stem for f in ROOT.glob("*.py"))
    assert flat == ["__init__", "__main__", "config"]
    packages = sorted(d.name for d in ROOT.iterdir() if (d / "__init__.py").is_file())
    assert packages == sorted(set(LAYERS) - {"config"})


def test_a_planted_upward_import_and_a_cycle_are_found(tmp_path):
    """The check itself, on a made-up tree: road importing sim (upward), and a cycle sim ↔
    v2x (one of its two edges is upward, whatever the order)."""
    for rel, text in (
        ("road/a.py", "from cavplan.sim.episode import run_episode\n"),
        ("sim/b.py", "def f():\n    import cavplan.v2x.link\n"),
        ("v2x/c.py", "from cavplan import sim\n"),
        ("planning/d.py", "from cavplan.road.path import ReferencePath\n"),
    ):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    bad = violations(imports(tmp_path))
    assert bad == ["road/a.py: road imports sim", "v2x/c.py: v2x imports sim"]
