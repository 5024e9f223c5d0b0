"""Rendering: rollout frames through MuJoCo's headless renderer, GIF output.

Skips (saying why) where no headless OpenGL context can be made, e.g. without
Debian's libosmesa6 on CPU. Uses the point mass for rollouts (compiles in
seconds) and an arm reset Data for the arm scene, so nothing here waits on
an arm step compile.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from PIL import Image

from skill_mjx import envs, render
from skill_mjx.envs.scene import load_model


@pytest.fixture(scope="module")
def headless():
    model = load_model("pointmass.xml")
    try:
        with render.renderer(model, 32, 24) as r:
            r.render()
    except Exception as err:  # no libOSMesa / EGL, or no PyOpenGL
        pytest.skip(f"headless GL ({render.gl_backend()}) unavailable: {type(err).__name__}: {err}")
    return render.gl_backend()


def test_rollout_gif(headless, tmp_path):
    out = render.render("pointmass-leftright", tmp_path / "pm.gif", steps=6, seed=1, width=64, height=48, fps=20)
    gif = Image.open(out)
    # 20 Hz control, 20 fps: the reset frame and one per step (Pillow may merge identical frames)
    assert gif.size == (64, 48) and 2 <= gif.n_frames <= 7
    assert out.stat().st_size > 0


def test_policy_is_called(headless, tmp_path):
    calls = []

    def policy(obs, key):
        calls.append(obs.shape)
        return np.zeros((obs.shape[0], 2), np.float32)

    render.render("pointmass-leftright", tmp_path / "p.gif", steps=3, policy=policy, width=32, height=24)
    assert calls == [(1, 4)] * 3


def test_arm_scene_frame(headless):
    env = envs.make("lwall-transfer")
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    (frame,) = render.draw(env.mj_model, [state.pipeline_state], width=96, height=72)
    assert frame.shape == (72, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image


def test_cli_writes_gif(headless, tmp_path):
    out = tmp_path / "cli.gif"
    argv = ["--task", "pointmass-leftright", "--out", str(out), "--steps", "2", "--width", "32", "--height", "24"]
    assert render.main(argv) == 0
    assert Image.open(out).size == (32, 24)


def test_mp4_without_encoder_says_so(tmp_path, monkeypatch):
    import shutil
    import sys

    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v2", None)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="ffmpeg"):
        render.write_video([np.zeros((8, 8, 3), np.uint8)], tmp_path / "x.mp4", fps=10)
