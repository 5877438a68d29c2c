"""Every ```python block in docs/ runs as written (per page, in order)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from torchrl_gofar.divergences import _REGISTRY
from torchrl_gofar.envs.registry import _TASKS

DOCS = sorted((Path(__file__).resolve().parents[1] / "docs").rglob("*.md"))
PAGES = [p for p in DOCS if "```python" in p.read_text()]


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_docs_python_blocks_run(page):
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    registry, tasks = dict(_REGISTRY), dict(_TASKS)
    namespace: dict = {"__name__": f"docs_{page.stem}"}
    try:
        for block in blocks:
            exec(compile(block, str(page), "exec"), namespace)
    finally:
        _REGISTRY.clear()
        _REGISTRY.update(registry)
        _TASKS.clear()  # pages may register example tasks
        _TASKS.update(tasks)


def test_the_losses_import_neither_simulators_nor_training_loops():
    """Layers import downward: objectives need no env, no collection, no online trainer."""
    import subprocess
    import sys

    code = (
        "import sys, torchrl_gofar.objectives\n"
        "bad = [m for m in ('gymnasium', 'gymnasium_robotics', 'dm_control', 'ogbench',\n"
        "       'torchrl_gofar.envs', 'torchrl_gofar.online', 'torchrl_gofar.data.collection',\n"
        "       'torchrl_gofar.evaluation') if m in sys.modules]\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
