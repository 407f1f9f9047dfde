"""Structure rules that keep the package layered (checked, not just documented)."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "pipeline"


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


# `pipeline train` is the three training stages in one command, by design (issue 18)
COMPOSES = {
    "train.py": {
        "pipeline.stages",
        "pipeline.stages.train_feasibility",
        "pipeline.stages.train_flow",
        "pipeline.stages.train_nets",
    }
}


def test_no_stage_imports_another_stage():
    for f in (PKG / "stages").glob("*.py"):
        bad = {m for m in _imports(f) if m.startswith("pipeline.stages")} - COMPOSES.get(
            f.name, set()
        )
        assert not bad, f"{f.name} imports {bad}"


def test_library_modules_do_not_import_stages():
    for f in PKG.rglob("*.py"):
        if "stages" in f.relative_to(PKG).parts or f.name == "cli.py":  # stages (packages too)
            continue
        bad = {m for m in _imports(f) if m.startswith("pipeline.stages")}
        assert not bad, f"{f.relative_to(PKG)} imports {bad}"


def test_torch_load_is_only_in_the_checkpoint_module_and_safe():
    for f in PKG.rglob("*.py"):
        text = f.read_text()
        if "torch.load(" in text:
            assert f.name == "checkpoint.py", f
            assert "weights_only=True" in text and "weights_only=False" not in text


# tests that are about the project, not one module: the DAG, benchmarks/, examples/, the
# composed params and these rules; whole-pipeline runs, injected faults and golden data
PROJECT_TESTS = {"benchmarks", "dag_deps", "examples", "params", "structure"}
CROSS_CUTTING = {"e2e", "faults", "golden", "__pycache__"}


def test_tests_mirror_the_package():
    """tests/<pkg>/ holds the tests of pipeline/<pkg>/; a top-level tests/test_<m>.py tests
    pipeline/<m>.py (or the project, PROJECT_TESTS)."""
    tests = PKG.parent / "tests"
    for d in tests.iterdir():
        if d.is_dir() and d.name not in CROSS_CUTTING:
            assert (PKG / d.name / "__init__.py").is_file(), f"tests/{d.name}/ mirrors no package"
    for f in tests.glob("test_*.py"):
        m = f.stem.removeprefix("test_")
        assert m in PROJECT_TESTS or (PKG / f"{m}.py").is_file(), (
            f"tests/{f.name} mirrors no module"
        )


def test_the_executor_package_stands_alone():
    """pipeline/graphexec/ imports nothing of ours but the extension loader (and itself)."""
    for f in (PKG / "graphexec").glob("*.py"):
        ours = {m for m in _imports(f) if m.startswith("pipeline")}
        bad = {m for m in ours if not m.startswith(("pipeline.graphexec", "pipeline.extension"))}
        assert not bad, f"graphexec/{f.name} imports {bad}"


def test_each_stage_command_has_the_module_named_as_it():
    """`pipeline X-Y` runs pipeline/stages/X_Y.py (or the package X_Y/): no mapping table."""
    from pipeline.cli import app

    names = [c.name or c.callback.__name__.replace("_", "-") for c in app.registered_commands]
    assert {"babble", "validate-negatives", "grasp-demo", "reach-map", "place-base"} <= set(names)
    for name in set(names) - {"params"}:  # params prints the composed config: no stage
        mod = name.replace("-", "_")
        stage = PKG / "stages"
        assert (stage / f"{mod}.py").is_file() or (stage / mod).is_dir(), name
