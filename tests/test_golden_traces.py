"""The training step reproduces the golden traces of the step it replaced (issue 31).

``tests/golden/traces.pt`` holds, for every method and profile of
``tests/golden/record.py``, the statistics of 25 updates and the final parameters
of the trainer's step of 2026-12-24 (the plain-tensor fast path, the TensorDict
losses for IQL / CQL), on the suite's tiny FetchReach dataset from
``torch.manual_seed(123)``. Today's :class:`~torchrl_gofar.training.UpdateStep`
must give the same numbers: every statistic at every update to rtol 1e-4 and every
parameter to 1e-4 of its tensor's scale (the two old paths agreed to that tolerance;
float rounding grows through Adam, so longer horizons would compare chaos).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))
from record import CASES, UPDATES, config, train  # noqa: E402

from torchrl_gofar.training import Trainer  # noqa: E402

TRACES = Path(__file__).resolve().parent / "golden" / "traces.pt"


@pytest.fixture(scope="module")
def golden():
    return torch.load(TRACES, weights_only=True)


def _relative_gap(a: dict, b: dict) -> tuple[float, str]:
    worst = (0.0, "")
    for key, x in a.items():
        if not x.is_floating_point():
            continue
        gap = float((x - b[key]).abs().max() / x.abs().max().clamp_min(1e-6))
        worst = max(worst, (gap, key))
    return worst


@pytest.mark.parametrize(("name", "algorithm", "options"), CASES, ids=[c[0] for c in CASES])
def test_step_reproduces_the_golden_trace(golden, cache, tmp_path, name, algorithm, options):
    want = golden[name]
    trainer = Trainer(config(cache, tmp_path, algorithm, **options), log=lambda *_: None)
    if trainer.dataset.checksum != want["dataset_sha256"]:
        pytest.fail(
            "the test dataset differs from the one the traces were recorded on "
            "(collection changed?); re-record with tests/golden/record.py if meant"
        )
    history = train(trainer, UPDATES)
    assert len(history) == len(want["stats"]) == UPDATES
    for k, (got, expected) in enumerate(zip(history, want["stats"], strict=True)):
        assert set(got) == set(expected), f"statistics differ at update {k}"
        for key, value in expected.items():
            torch.testing.assert_close(
                got[key], value, rtol=1e-4, atol=1e-5, msg=f"{name}: {key} at update {k}"
            )
    params = trainer.algorithm.state_dict()
    assert set(params) == set(want["parameters"])
    gap, key = _relative_gap(want["parameters"], params)
    assert gap < 1e-4, (name, key, gap)
    # the weights moved: a trace of an untrained network would prove nothing
    assert trainer.algorithm.optimizer.state
