"""The layout contract of DESIGN.md: no pipeline stage imports another stage; what stages share
lives in `terrainforge/stages/evidence.py` (and in helpers outside `stages/`)."""

import ast
from pathlib import Path

import terrainforge.stages

STAGES_DIR = Path(terrainforge.stages.__file__).parent
SHARED = {"evidence", "__init__"}


def stage_imports(path: Path) -> set[str]:
    """The modules of terrainforge.stages that one module imports, anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module.startswith("terrainforge.stages."):
                found.add(node.module.split(".")[2])
            elif node.module == "terrainforge.stages":
                found |= {a.name for a in node.names}
            elif node.level and path.parent == STAGES_DIR:  # a relative import inside stages/
                found.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[2] for a in node.names if a.name.startswith("terrainforge.stages.")}
    return found


def test_no_stage_imports_another_stage():
    modules = sorted(STAGES_DIR.glob("*.py"))
    assert len(modules) >= 12
    bad = {p.stem: sorted(stage_imports(p) - SHARED - {p.stem}) for p in modules}
    assert {name: others for name, others in bad.items() if others} == {}


def test_evidence_imports_no_stage():
    assert stage_imports(STAGES_DIR / "evidence.py") == set()


def test_the_check_sees_a_stage_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from terrainforge.stages.fit import fit_boxes\n"
                     "import terrainforge.stages.expand\nfrom terrainforge.stages import settle\n")
    assert stage_imports(probe) == {"fit", "expand", "settle"}
