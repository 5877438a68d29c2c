"""Smoke test of recipes/quickstart.py, the point-mass GoFAR demo (a few updates on tiny data)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

QUICKSTART = Path(__file__).resolve().parents[1] / "recipes" / "quickstart.py"


def test_quickstart_runs_end_to_end(capsys):
    spec = importlib.util.spec_from_file_location("quickstart", QUICKSTART)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    results = module.main(
        [
            "--episodes",
            "20",
            "--updates",
            "15",
            "--batch-size",
            "64",
            "--eval-episodes",
            "16",
            "--width",
            "32",
        ]
    )
    assert set(results) == {"GoFAR", "random (behaviour)"}
    for metrics in results.values():
        assert set(metrics) == {"discounted_return", "final_distance", "success_rate"}
        assert 0.0 <= metrics["success_rate"][0] <= 1.0
    assert "success rate" in capsys.readouterr().out
