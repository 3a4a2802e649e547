"""The README's Python example runs as written and prints what the README says it prints.

It reads SOTA (José Miguel Cano Santín 2019, CC BY 4.0) through fastvg.data.find_dataset, as a user's
copy would be found; skipped when SOTA is absent.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from conftest import NO_SOTA, REPO, SOTA


def readme_example() -> tuple[str, str]:
    """(the code of the README's Python API section, the output shown after it)."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    code = re.search(r"```python\n(.*?)```", section, re.S)
    shown = re.search(r"```text\n(.*?)```", section, re.S)
    assert code and shown, "the README's Python API section needs a python block and a text block after it"
    return code.group(1), shown.group(1)


def test_the_readme_has_a_self_contained_example():
    code, shown = readme_example()
    compile(code, "README.md", "exec")
    assert "import" in code and shown.strip()
    assert "find_dataset(" in code or "../shared" not in code  # paths resolve from anywhere


def test_the_readme_example_prints_what_the_readme_says(tmp_path):
    if not SOTA.is_dir():
        pytest.skip(NO_SOTA)
    code, shown = readme_example()
    env = {**os.environ, "FASTVG_DATA": str(SOTA.parent), "FASTVG_PROGRESS": "0"}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout == shown
