"""Optional rendering of evaluation episodes to a video or GIF.

MuJoCo renders off-screen through an OpenGL backend chosen with the
``MUJOCO_GL`` environment variable: ``egl`` (needs ``libegl1`` plus a Mesa or
vendor EGL driver, e.g. Debian's ``libegl1 libegl-mesa0 libgl1-mesa-dri``) or
``osmesa`` (needs ``libosmesa6``). Without one, creating the GL context raises
or, with some drivers, aborts the process, so :func:`rendering_available`
probes the backends in a subprocess.

Only tasks whose builder forwards keyword arguments to ``gymnasium.make`` and
whose base env is a TorchRL ``GymWrapper`` can be rendered (all
gymnasium-robotics tasks can); others raise a ``RuntimeError``.

``.gif`` files are written with imageio's Pillow plugin (always available
with imageio + Pillow); ``.mp4`` needs an ffmpeg backend for imageio
(``pip install imageio-ffmpeg``) and raises a ``RuntimeError`` saying so
without one.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from torchrl_gofar.envs.registry import get_task, make_env

__all__ = ["gl_backend", "probe_backend", "render_episodes", "rendering_available"]

#: backends tried, in order, when ``MUJOCO_GL`` is not set.
CANDIDATE_BACKENDS = ("egl", "osmesa")

_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><light pos='0 0 1'/><geom type='sphere' size='0.1'/></worldbody></mujoco>"
)
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
renderer = mujoco.Renderer(model, 16, 16)
renderer.update_scene(data)
image = renderer.render()
renderer.close()
assert image.shape == (16, 16, 3), image.shape
print("ok")
"""


@functools.cache
def probe_backend(backend: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Try MuJoCo off-screen rendering with ``MUJOCO_GL=backend`` in a subprocess.

    Returns ``(works, message)``; ``message`` says why it failed (the last line
    of the subprocess's error output, or the signal that killed it). Results
    are cached per backend for the life of the process.
    """
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return False, f"{backend}: probe timed out after {timeout:.0f} s"
    if proc.returncode == 0 and proc.stdout.strip().endswith("ok"):
        return True, f"{backend}: ok"
    if proc.returncode < 0:
        try:
            why = f"killed by {signal.Signals(-proc.returncode).name}"
        except ValueError:
            why = f"killed by signal {-proc.returncode}"
    else:
        lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
        why = lines[-1] if lines else f"exit code {proc.returncode}"
    return False, f"{backend}: {why}"


def _candidates() -> tuple[str, ...]:
    requested = os.environ.get("MUJOCO_GL")
    return (requested.lower(),) if requested else CANDIDATE_BACKENDS


def gl_backend() -> str | None:
    """The first working backend (``MUJOCO_GL`` if set, else egl then osmesa), or None."""
    for backend in _candidates():
        if probe_backend(backend)[0]:
            return backend
    return None


def rendering_available() -> bool:
    """Whether MuJoCo can render off-screen here (probed in a subprocess, cached)."""
    return gl_backend() is not None


def _no_backend_message() -> str:
    reasons = "; ".join(probe_backend(b)[1] for b in _candidates())
    return (
        "No OpenGL backend works for MuJoCo off-screen rendering "
        f"({reasons}). Install EGL (Debian: apt-get install libegl1 libegl-mesa0 "
        "libgl1-mesa-dri) or OSMesa (apt-get install libosmesa6), or set MUJOCO_GL "
        "to a backend that works."
    )


def _require_backend() -> str:
    backend = gl_backend()
    if backend is None:
        raise RuntimeError(_no_backend_message())
    platform = os.environ.get("PYOPENGL_PLATFORM")
    if platform and platform.lower() != backend:
        raise RuntimeError(
            f"PYOPENGL_PLATFORM={platform!r} conflicts with the rendering backend "
            f"{backend!r}; unset it or set MUJOCO_GL={platform.lower()} before rendering."
        )
    if "OpenGL" in sys.modules and not platform:
        raise RuntimeError(
            "PyOpenGL was imported before a rendering backend was chosen; set "
            f"MUJOCO_GL={backend} (and PYOPENGL_PLATFORM={backend}) before importing "
            "mujoco / OpenGL."
        )
    return backend


def _gym_env_of(env):
    """The gymnasium env under a TorchRL env (through transforms), or None."""
    base = getattr(env, "base_env", env)
    return getattr(base, "_env", None)


def _write(path: Path, frames: list[np.ndarray], fps: int) -> None:
    import imageio.v2 as imageio
    import imageio.v3 as iio

    suffix = path.suffix.lower()
    if suffix == ".gif":
        # Pillow plugin: duration is per frame, in milliseconds.
        iio.imwrite(
            path, np.stack(frames), plugin="pillow", duration=max(1, round(1000 / fps)), loop=0
        )
    elif suffix == ".mp4":
        try:
            writer = imageio.get_writer(path, fps=fps, macro_block_size=1)
        except Exception as err:  # no ffmpeg plugin / binary
            raise RuntimeError(
                f"Cannot write {path.name}: imageio has no ffmpeg backend ({err}). "
                "Install imageio-ffmpeg (pip install imageio-ffmpeg) or write a .gif."
            ) from err
        with writer:
            for frame in frames:
                writer.append_data(frame)
    else:
        raise ValueError(f"Unsupported video extension {path.suffix!r}: use .gif or .mp4.")


def render_episodes(
    policy: Callable | None,
    task_name: str,
    path: str | os.PathLike,
    *,
    episodes: int = 2,
    seed: int = 0,
    fps: int = 25,
    width: int = 256,
    height: int = 256,
    max_steps: int | None = None,
    markers: Callable | None = None,
    env_kwargs: dict | None = None,
) -> Path:
    """Roll out ``policy`` on a task and write the frames to ``path``.

    Args:
        policy: a callable mapping the env's tensordict to one holding an
            ``"action"`` entry (e.g. a ``TensorDictModule`` actor); it runs
            under ``torch.no_grad()`` with the deterministic exploration type.
            ``None`` takes uniformly random actions.
        task_name: a registered task (see
            :func:`~torchrl_gofar.envs.available_tasks`) rendered with
            gymnasium's ``rgb_array`` mode.
        path: output file; ``.gif`` or ``.mp4`` (by extension).
        episodes: number of evaluation episodes, concatenated.
        seed: seeds the env (hence the episodes' goals).
        fps: frames per second of the output.
        width, height: frame size in pixels.
        max_steps: cut each episode after this many steps (default: the
            task's own horizon).
        markers: ``markers(td) -> [dict, ...]``: extra spheres drawn in each
            frame after a step, as gymnasium's MuJoCo ``add_marker`` options
            (``pos``, ``size``, ``rgba``); e.g. a planner's subgoals, which
            :class:`~torchrl_gofar.planning.HierarchicalPolicy` writes into ``td``.
        env_kwargs: more keyword arguments for the task's env builder.

    Returns:
        the path written.

    Sets ``MUJOCO_GL`` (and, if unset, ``PYOPENGL_PLATFORM``) in this process
    to the first working backend.

    Raises:
        RuntimeError: when no OpenGL backend works, the task cannot be
            rendered, or the format's writer is missing.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

    path = Path(path)
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"Unsupported video extension {path.suffix!r}: use .gif or .mp4.")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}.")
    task = get_task(task_name)
    backend = _require_backend()
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    try:
        env = make_env(
            task, render_mode="rgb_array", width=width, height=height, **(env_kwargs or {})
        )
    except TypeError as err:
        raise RuntimeError(
            f"Task {task.name!r} does not support rgb_array rendering ({err})."
        ) from err
    gym_env = _gym_env_of(env)
    if gym_env is None or not hasattr(gym_env, "render"):
        env.close()
        raise RuntimeError(f"Task {task.name!r} is not backed by a gymnasium env; cannot render.")

    def frame(td=None) -> np.ndarray:
        if markers is not None and td is not None:
            # gymnasium's off-screen viewer draws its queued markers once, then clears them
            viewer = gym_env.unwrapped.mujoco_renderer._get_viewer("rgb_array")
            for marker in markers(td):
                viewer.add_marker(**marker)
        image = gym_env.render()
        if image is None:
            raise RuntimeError(f"Task {task.name!r} returned no rgb_array frame.")
        return np.ascontiguousarray(image[..., :3], dtype=np.uint8)

    limit = task.max_steps if max_steps is None else max_steps
    frames: list[np.ndarray] = []
    try:
        env.set_seed(seed)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(episodes):
                td = env.reset()
                frames.append(frame())
                for _ in range(limit):
                    if policy is None:
                        td = env.rand_action(td)
                    else:
                        td = policy(td)
                    td = env.step(td)
                    frames.append(frame(td))
                    if td.get(("next", "done")).any():
                        break
                    td = step_mdp(td)
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    _write(path, frames, fps)
    return path
