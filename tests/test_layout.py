"""The package layout is the pipeline: stage subpackages, one-way imports, no reaching into privates.

Every module of ``pgnn_casadi`` is parsed (``ast``, nothing is imported) and each ``from ... import``
that lands in the package is resolved to its absolute module. Three rules, each a failing test:

* no module imports a private name (a module path component or an imported name starting with ``_``)
  of *another* subpackage: across stages only the subpackage's ``__init__`` is the interface;
* a stage imports only from stages above it in :data:`STAGES` (data flow one way);
* every name a subpackage's ``__init__`` re-exports is defined once in the package (one class per
  concept: no two ``ContractionWarning``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "pgnn_casadi"

#: The stages in the order data flows; a stage may import only from those before it.
STAGES: tuple[str, ...] = (
    "plant",
    "sim",
    "identify",
    "reduce",
    "feedforward",
    "learn",
    "closed_loop",
    "codegen",
    "plots",
    "pipeline",
    "cli",
)
#: Modules at the top of the package that every stage may use.
SHARED: tuple[str, ...] = ("errors", "files")


def _modules() -> list[Path]:
    """The package's modules (``examples/`` holds shipped data: the campaign and its scripts)."""
    return sorted(
        p for p in PKG.rglob("*.py") if "examples" not in p.relative_to(PKG).parts[:1] or p.name == "__init__.py"
    )


def _dotted(path: Path) -> list[str]:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return parts


def _imports(path: Path) -> list[tuple[int, list[str], list[str]]]:
    """``(line, absolute module parts, imported names)`` of every import into the package."""
    parts = _dotted(path)
    package = parts[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                mod = base + (node.module.split(".") if node.module else [])
            else:
                mod = node.module.split(".") if node.module else []
            if mod[:1] == ["pgnn_casadi"]:
                out.append((node.lineno, mod, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "pgnn_casadi":
                    out.append((node.lineno, a.name.split("."), []))
    return out


def _stage(parts: list[str]) -> str | None:
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in STAGES) else None


def test_the_stages_are_subpackages() -> None:
    for stage in STAGES:
        assert (PKG / stage / "__init__.py").is_file(), f"stage {stage} is not a subpackage"
    flat = sorted(p.stem for p in PKG.glob("*.py") if p.stem not in ("__init__", "__main__", *SHARED))
    assert flat == [], f"modules outside the stage subpackages: {flat}"


def test_no_private_import_across_subpackages() -> None:
    bad = []
    for path in _modules():
        me = _dotted(path)
        mine = _stage(me)
        for line, mod, names in _imports(path):
            theirs = _stage(mod)
            if theirs is None or theirs == mine:
                continue
            private = [p for p in mod[2:] if p.startswith("_")] + [n for n in names if n.startswith("_")]
            if private:
                bad.append(f"{path.relative_to(PKG.parent)}:{line} imports {'.'.join(mod)}: {private}")
    assert not bad, "private names imported across subpackages:\n" + "\n".join(bad)


def test_stages_import_only_from_stages_above() -> None:
    order = {s: i for i, s in enumerate(STAGES)}
    bad = []
    for path in _modules():
        me = _dotted(path)
        mine = _stage(me)
        if mine is None:
            # the shared top-level modules import no stage at all (the package __init__ only lazily)
            if me[-1] in SHARED:
                for line, mod, _ in _imports(path):
                    if _stage(mod) is not None:
                        bad.append(f"{path.relative_to(PKG.parent)}:{line} (shared) imports {'.'.join(mod)}")
            continue
        for line, mod, _ in _imports(path):
            theirs = _stage(mod)
            if theirs is not None and order[theirs] > order[mine]:
                bad.append(f"{path.relative_to(PKG.parent)}:{line} ({mine}) imports {'.'.join(mod)} ({theirs})")
    assert not bad, "imports against the data flow:\n" + "\n".join(bad)


def _defined(path: Path) -> set[str]:
    names = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            names.add(node.name)
    return names


def test_one_definition_per_public_class_and_function() -> None:
    where: dict[str, list[str]] = {}
    for path in _modules():
        for name in _defined(path):
            if not name.startswith("_"):
                where.setdefault(name, []).append(str(path.relative_to(PKG.parent)))
    # register/ run are the CLI modules' entry points (one per subcommand, by design)
    twice = {n: p for n, p in where.items() if len(p) > 1 and n not in ("register", "run")}
    assert not twice, f"public names defined more than once: {twice}"


@pytest.mark.parametrize("stage", STAGES)
def test_every_reexported_name_resolves(stage: str) -> None:
    import importlib

    mod = importlib.import_module(f"pgnn_casadi.{stage}")
    missing = [n for n in getattr(mod, "__all__", ()) if not hasattr(mod, n)]
    assert not missing, f"pgnn_casadi.{stage}.__all__ names that do not resolve: {missing}"
