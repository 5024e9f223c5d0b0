"""Render a rollout of any registered task to GIF or MP4 with MuJoCo's renderer.

The rollout runs the learner-facing env (`wrap` + `VmapEnv`, jitted step) with
random actions or a policy ``policy(obs_batch, key) -> action_batch``; env 0
of the batch is drawn. Each frame's `mjx.Data` is brought back with
`mjx.get_data`, completed with `mujoco.mj_forward` (a reset Data carries
home-layout derived fields, see `envs/arm.py`) and drawn by `mujoco.Renderer`
through a headless OpenGL context: OSMesa on CPU (Debian: `libosmesa6`), EGL
where JAX runs on a GPU; ``MUJOCO_GL=osmesa|egl`` overrides the choice. The
context is picked when the renderer is made, so this works whatever imported
mujoco first. GIFs are written with Pillow; MP4 needs imageio (with its ffmpeg
plugin) or an ``ffmpeg`` binary on PATH.

    python -m skill_mjx.render --task railpush-transfer --out runs/railpush.gif --steps 150
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable, Iterator, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

Policy = Callable[[jax.Array, jax.Array], jax.Array]


def gl_backend() -> str:
    """The headless GL backend to use: $MUJOCO_GL if it names one, else egl on GPU, osmesa on CPU."""
    chosen = os.environ.get("MUJOCO_GL", "").lower().strip()
    if chosen in ("egl", "osmesa"):
        return chosen
    return "egl" if jax.default_backend() == "gpu" else "osmesa"


class GLUnavailable(RuntimeError):
    """No headless OpenGL context could be made here (no OSMesa library, no EGL driver)."""


_GL_FIX = {
    "osmesa": "install OSMesa (Debian/Ubuntu: apt install libosmesa6), or set MUJOCO_GL=egl where a GPU driver provides EGL",
    "egl": "EGL needs a GPU driver's libEGL; on a machine without one set MUJOCO_GL=osmesa (Debian/Ubuntu: apt install libosmesa6)",
}


def _context_class(backend: str):
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)  # read by PyOpenGL when mujoco's context module loads
    return importlib.import_module(f"mujoco.{backend}").GLContext


@contextlib.contextmanager
def renderer(model: mujoco.MjModel, width: int, height: int, backend: str | None = None) -> Iterator[mujoco.Renderer]:
    """A `mujoco.Renderer` on a headless context, closed on exit."""
    from mujoco.rendering.classic import gl_context

    backend = backend or gl_backend()
    saved = getattr(gl_context, "GLContext", None)
    try:
        gl_context.GLContext = _context_class(backend)  # the renderer makes its context from this module attribute
        r = mujoco.Renderer(model, height=height, width=width)
    except ValueError:  # the renderer's own checks of its arguments (e.g. a size beyond the framebuffer)
        raise
    except Exception as err:  # no library, no driver, no PyOpenGL: the context could not be made
        raise GLUnavailable(f"headless GL ({backend}) unavailable: {type(err).__name__}: {err} -- {_GL_FIX.get(backend, 'set MUJOCO_GL=osmesa or egl')}") from err
    finally:
        gl_context.GLContext = saved
    try:
        yield r
    finally:
        r.close()


def _first(tree):
    return jax.tree.map(lambda x: x[0], tree)


def rollout(
    task: str,
    steps: int,
    seed: int = 0,
    policy: Policy | None = None,
    num_envs: int = 1,
    stage: str = "pretrain",
) -> tuple[object, list[mjx.Data]]:
    """Run `steps` control steps of `task`; returns the env and env 0's Data per step (reset included)."""
    from skill_mjx import envs

    env = envs.make(task, stage)
    venv = envs.VmapEnv(envs.wrap(env), num_envs)
    key, k_reset = jax.random.split(jax.random.PRNGKey(seed))
    state = jax.jit(venv.reset)(k_reset)
    step = jax.jit(venv.step)
    frames = [_first(state.pipeline_state)]
    for _ in range(steps):
        key, k_act = jax.random.split(key)
        if policy is None:
            action = jax.random.uniform(k_act, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
        else:
            action = jnp.asarray(policy(state.obs, k_act))
        state = step(state, action)
        frames.append(_first(state.pipeline_state))
    return env, frames


def control_dt(env) -> float:
    """Seconds of simulated time per control step of `env`."""
    dt = getattr(env, "control_dt", None)
    if dt is None:
        substeps = getattr(env, "substeps", None) or getattr(getattr(env, "spec", None), "substeps", 1)
        dt = float(env.mj_model.opt.timestep) * substeps
    return dt


def draw(
    mj_model: mujoco.MjModel,
    datas: Sequence[mjx.Data],
    width: int = 320,
    height: int = 240,
    camera: str | int = "front",
) -> list[np.ndarray]:
    """RGB frames [height, width, 3] (uint8) of unbatched MJX Data."""
    with renderer(mj_model, width, height) as r:
        return _frames(r, mj_model, datas, camera)


def _frames(r: mujoco.Renderer, mj_model: mujoco.MjModel, datas: Sequence[mjx.Data], camera: str | int) -> list[np.ndarray]:
    if isinstance(camera, str) and mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        camera = -1  # scenes without that camera: MuJoCo's free camera
    images = []
    for d in datas:
        mj = mjx.get_data(mj_model, jax.device_get(d))
        mujoco.mj_forward(mj_model, mj)
        r.update_scene(mj, camera=camera)
        images.append(r.render().copy())
    return images


VIDEO_FORMATS = (".gif", ".mp4")


def _video_format(out: Path) -> str:
    """`out`'s suffix, lower case, if it is a format `write_video` writes."""
    suffix = Path(out).suffix.lower()
    if suffix not in VIDEO_FORMATS:
        raise ValueError(f"unsupported video format {suffix!r}: use .gif or .mp4")
    return suffix


def write_video(frames: Sequence[np.ndarray], out: Path, fps: float) -> Path:
    """Write frames as GIF (Pillow) or MP4 (imageio, else an ffmpeg binary)."""
    out = Path(out)
    suffix = _video_format(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        duration = max(20, int(round(1000.0 / fps)))  # GIF delays are in 10 ms; viewers clamp < 20 ms
        images[0].save(out, save_all=True, append_images=images[1:], duration=duration, loop=0)
        return out
    try:
        import imageio.v2 as imageio

        imageio.mimwrite(out, list(frames), fps=fps)
        return out
    except ImportError:
        pass
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise RuntimeError("MP4 needs imageio (with imageio-ffmpeg) or an ffmpeg binary on PATH; write a .gif instead")
    h, w = frames[0].shape[:2]
    cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", str(fps), "-i", "-", "-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", str(out)]
    subprocess.run(cmd, input=b"".join(np.ascontiguousarray(f).tobytes() for f in frames), check=True)
    return out


def render(
    task: str,
    out: str | Path,
    steps: int = 100,
    seed: int = 0,
    policy: Policy | None = None,
    width: int = 320,
    height: int = 240,
    camera: str | int = "front",
    fps: float = 25.0,
    num_envs: int = 1,
    stage: str = "pretrain",
) -> Path:
    """Roll out `task` and write a video of env 0 to `out` (.gif or .mp4).

    Frames are taken every round(env_rate / fps) control steps, so the video
    plays in real time at about `fps`.
    """
    from skill_mjx import envs

    _video_format(out)
    model = envs.make(task, stage).mj_model  # an unknown task fails first, naming the closest (built once)
    with renderer(model, width, height) as r:  # then missing headless GL, before the rollout compiles
        env, datas = rollout(task, steps, seed, policy, num_envs, stage)
        dt = control_dt(env)
        every = max(1, int(round(1.0 / (fps * dt))))
        frames = _frames(r, model, datas[::every], camera)
    return write_video(frames, Path(out), fps=1.0 / (every * dt))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m skill_mjx.render", description="Render a rollout of a task to GIF/MP4.")
    p.add_argument("--task", required=True, help="registered task or family name")
    p.add_argument("--out", required=True, type=Path, help="output .gif or .mp4")
    p.add_argument("--steps", type=int, default=100, help="control steps to roll out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stage", choices=("pretrain", "transfer"), default="pretrain", help="for a family name")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--camera", default="front", help="camera name (the arm scenes have 'front')")
    p.add_argument("--fps", type=float, default=25.0)
    args = p.parse_args(argv)
    from skill_mjx.envs import import_task_modules_or_report

    if (rc := import_task_modules_or_report()) is not None:  # SKILL_MJX_TASK_MODULES: tasks of one's own
        return rc
    try:
        _video_format(args.out)
    except ValueError as e:
        p.error(f"--out {args.out}: {e}")
    from skill_mjx import envs

    try:
        out = render(args.task, args.out, args.steps, args.seed, width=args.width, height=args.height,
                     camera=args.camera, fps=args.fps, stage=args.stage)
    except (GLUnavailable, envs.UnknownTaskError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
