"""The seams of issue 12 that a reader should not have to remember: checked on the source itself."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "fastvg"
#: The memory's writing methods: only the Agent calls them (it keeps its support set and head in step).
MEMORY_WRITES = {"add", "add_many", "remove", "forget", "forget_all", "rename", "import_folder", "import_frames"}


def _receiver(node: ast.expr) -> str:
    return ast.unparse(node)


def test_no_interface_writes_to_the_memory():
    """interfaces/ go through Agent methods: no call X.memory.<write>(...) or <Memory>.<write>(...)."""
    found = []
    for path in sorted((SRC / "interfaces").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        memories = {
            t.id
            for node in ast.walk(tree)
            if isinstance(node, ast.withitem)
            and isinstance(node.context_expr, ast.Call)
            and "Memory.open" in ast.unparse(node.context_expr)
            and isinstance(t := node.optional_vars, ast.Name)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in MEMORY_WRITES:
                recv = _receiver(node.func.value)
                if recv.endswith(".memory") or recv == "memory" or recv in memories:
                    found.append(f"{path.relative_to(SRC)}:{node.lineno}: {ast.unparse(node.func)}")
    assert found == [], "interfaces must use the Agent's write methods:\n" + "\n".join(found)


def test_no_module_reaches_into_the_agent():
    """Nothing outside agent.py touches the agent's private state (agent._model, agent._support, ...)."""
    found = []
    for path in sorted(SRC.rglob("*.py")):
        if path.name == "agent.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Attribute)
                and node.attr in {"_model", "_support", "_update_model", "_refit"}
                and "agent" in ast.unparse(node.value)
            ):
                found.append(f"{path.relative_to(SRC)}:{node.lineno}: {ast.unparse(node)}")
            if isinstance(node, ast.ImportFrom) and node.module == "fastvg.agent":
                found += [
                    f"{path.relative_to(SRC)}:{node.lineno}: {a.name}" for a in node.names if a.name.startswith("_")
                ]
    assert found == []


def test_the_vision_backends_import_no_cycle():
    """onnx_backend imports the EfficientNet-Lite leaf module, never encoders (which imports it lazily)."""
    for name in ("onnx_backend.py", "efficientnet_lite.py"):
        tree = ast.parse((SRC / "vision" / name).read_text(encoding="utf-8"))
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert "fastvg.vision.encoders" not in imported, name
