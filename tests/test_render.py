"""Optional rendering: skipped cleanly where no OpenGL backend works."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_gofar.envs import render


def _require_gl():
    if not render.rendering_available():
        reasons = "; ".join(render.probe_backend(b)[1] for b in render._candidates())
        pytest.skip(f"no OpenGL backend for MuJoCo off-screen rendering ({reasons})")


def test_probe_reports_unknown_backend():
    works, message = render.probe_backend("no-such-backend")
    assert not works and message.startswith("no-such-backend:")


def test_render_fetch_reach_gif(tmp_path):
    _require_gl()
    import imageio.v3 as iio

    path = render.render_episodes(
        None, "FetchReach", tmp_path / "reach.gif", episodes=1, max_steps=6, width=64, height=48
    )
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == 7  # reset frame + 6 steps
    assert frames.shape[1:3] == (48, 64) and frames.dtype == np.uint8
    assert frames.std() > 5  # not a blank image
    assert np.abs(np.diff(frames.astype(np.int16), axis=0)).sum() > 0  # the arm moved


def test_bad_extension_and_no_backend(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=".gif or .mp4"):
        render.render_episodes(None, "FetchReach", tmp_path / "x.avi")
    # a backend that cannot work gives a clear RuntimeError, not a crash
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    assert not render.rendering_available()
    with pytest.raises(RuntimeError, match="No OpenGL backend works"):
        render.render_episodes(None, "FetchReach", tmp_path / "x.gif")


def test_markers_are_drawn_in_the_frames(tmp_path):
    _require_gl()
    import imageio.v3 as iio

    def far_marker(td):  # a big sphere in front of the default camera
        return [
            {
                "pos": np.array([1.3, 0.75, 0.7]),
                "size": np.full(3, 0.08),
                "rgba": np.array([1.0, 0.85, 0.0, 1.0]),
            }
        ]

    common = dict(episodes=1, max_steps=2, width=64, height=48, seed=0)
    plain = iio.imread(
        render.render_episodes(None, "FetchReach", tmp_path / "a.gif", **common), index=None
    )
    marked = iio.imread(
        render.render_episodes(
            None, "FetchReach", tmp_path / "b.gif", markers=far_marker, **common
        ),
        index=None,
    )
    assert np.array_equal(plain[0], marked[0])  # the reset frame has no step yet
    assert np.abs(plain[1:].astype(np.int16) - marked[1:]).sum() > 1000
