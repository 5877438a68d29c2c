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
