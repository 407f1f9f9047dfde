"""dvc.yaml's deps are true (issue 18): each stage lists every pipeline module its command
imports (the stage module, the CLI and config, and everything reachable from them, lazy
imports inside functions included), and nothing it does not import."""

import ast
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "pipeline"
COMMANDS = (  # each runs pipeline.stages.<its name with _ for ->
    "babble",
    "validate-negatives",
    "train",
    "train-feasibility",
    "train-flow",
    "train-nets",
    "evaluate",
    "grasp-demo",
    "reach-map",
    "place-base",
    "path-check",
    "export",
    "summary",
)


def stage_module(command: str) -> str:
    return f"pipeline.stages.{command.replace('-', '_')}"


def module_file(name: str) -> Path | None:
    """The file of module ``pipeline.x.y`` (a package's __init__.py; a compiled
    extension's C source), or None."""
    parts = name.split(".")
    if parts[0] != "pipeline":
        return None
    base = ROOT.joinpath(*parts)
    for f in (base.with_suffix(".py"), base / "__init__.py", base.with_suffix(".c")):
        if f.is_file():
            return f
    return None


def _nodes(tree: ast.Module):
    """Every node of the module except a PEP 562 ``__getattr__`` (the package's lazy facade:
    its import runs only when a caller touches that attribute, and who does imports the
    module directly)."""
    for top in tree.body:
        if isinstance(top, ast.FunctionDef) and top.name == "__getattr__":
            continue
        yield from ast.walk(top)


def imports_of(path: Path) -> set[str]:
    """Every ``pipeline`` module ``path`` imports, at any depth of its code."""
    found = set()
    for node in _nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}  # submodules by name
    return {n for n in found if n.split(".")[0] == "pipeline"}


def closure(*modules: str) -> set[Path]:
    """The files of ``modules`` and of everything they import, transitively (a module's
    parent packages' __init__.py run on import, so they count)."""
    todo, seen = list(modules), set()
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for i in range(1, len(parts) + 1):
            f = module_file(".".join(parts[:i]))
            if f is not None and f not in seen:
                seen.add(f)
                todo.extend(imports_of(f) if f.suffix == ".py" else ())
    return {f for f in seen if f.stat().st_size > 0}  # empty __init__.py files hold nothing


def _stages():
    dag = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    for name, st in dag["stages"].items():
        words = st["cmd"].split()
        command = next(w for w in words[1:] if w in COMMANDS)
        yield name, command, [d for d in st.get("deps", []) if isinstance(d, str)]


STAGES = list(_stages())


def _covered(f: Path, deps: list[str]) -> bool:
    rel = f.relative_to(ROOT).as_posix()
    return any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in deps)


@pytest.mark.parametrize(("stage", "command", "deps"), STAGES, ids=[s[0] for s in STAGES])
def test_stage_deps_are_its_import_closure(stage, command, deps):
    need = closure(stage_module(command), "pipeline.cli", "pipeline.config")
    missing = sorted(f.relative_to(ROOT).as_posix() for f in need if not _covered(f, deps))
    assert not missing, f"{stage}: dvc.yaml misses {missing}"
    code = [d for d in deps if d.startswith("pipeline")]
    extra = [d for d in code if not any(_covered(f, [d]) for f in need)]
    assert not extra, f"{stage}: dvc.yaml lists {extra}, which it never imports"


def test_closure_sees_lazy_imports():
    """The closure follows imports inside functions (the stages import lazily)."""
    files = {f.relative_to(ROOT).as_posix() for f in closure("pipeline.stages.grasp_demo")}
    assert "pipeline/solve.py" in files and "pipeline/kinematics/robot.py" in files
    assert "pipeline/stages/train.py" not in files
    assert "pipeline/ik/_native.c" in files  # the compiled kernel's source counts


def _outs(stage: dict) -> set[str]:
    """A stage's output paths (an entry with options is a one-key mapping)."""
    return {o if isinstance(o, str) else next(iter(o)) for o in stage.get("outs", [])}


def test_model_readers_depend_on_the_exported_graphs():
    """A stage that loads the run's model through the facade also reads the ONNX graphs
    exported beside model.pt (``ReachabilityModel.load`` takes them while their digest
    matches), so it lists them: ``dvc repro evaluate`` then runs export first, and a stale
    graph file cannot sit upstream of recorded figures."""
    from pipeline.models.inference import GRAPHS

    dag = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    facade = PKG / "models" / "api.py"
    graphs = [f"${{paths.run}}/{g}" for g in GRAPHS]
    readers = set()
    for name, command, deps in STAGES:
        if (
            "${paths.run}/model.pt" in deps
            and facade in closure(stage_module(command))
            and not _outs(dag[name]) & set(graphs)
        ):
            readers.add(name)
            missing = [g for g in graphs if g not in deps]
            assert not missing, f"{name}: dvc.yaml misses the exported graphs {missing}"
    assert {"evaluate", "grasp-demo"} <= readers
