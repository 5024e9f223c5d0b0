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
    except render.GLUnavailable as err:  # no libOSMesa / EGL, or no PyOpenGL: the message names which
        pytest.skip(str(err))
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


def test_no_headless_gl_is_one_clear_error_before_any_rollout(tmp_path, monkeypatch, capsys):
    def no_library(backend):
        raise ImportError("libOSMesa.so.8: cannot open shared object file")

    monkeypatch.setattr(render, "_context_class", no_library)
    monkeypatch.setattr(render, "rollout", lambda *a, **k: pytest.fail("rolled out (and compiled) with no GL context"))
    out = tmp_path / "x.gif"
    assert render.main(["--task", "pointmass-leftright", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    # names the backend, what failed and the fix; no traceback, no file
    assert err.startswith("error: headless GL (") and "libOSMesa.so.8" in err and "MUJOCO_GL=" in err, err
    assert "Traceback" not in err and not out.exists()
    # the renderer's own argument checks (made before it asks for a context) are not taken for a
    # missing library
    monkeypatch.undo()
    with pytest.raises(ValueError, match="framebuffer"):
        with render.renderer(load_model("pointmass.xml"), 100000, 24):
            pass


def test_cli_names_an_unknown_task_and_a_wrong_format(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(render, "_context_class", lambda backend: pytest.fail("made a GL context for an unknown task"))
    assert render.main(["--task", "pointmass-lefright", "--out", str(tmp_path / "x.gif")]) == 2
    assert "unknown task 'pointmass-lefright' (did you mean 'pointmass-leftright'?)" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        render.main(["--task", "pointmass-leftright", "--out", str(tmp_path / "x.avi")])
    assert exit_info.value.code == 2 and "unsupported video format '.avi'" in capsys.readouterr().err
