"""Loading MJCF scenes safely and stepping them in MJX.

A scene may only include or reference files inside its own root folder
(`envs_xml/`, or a folder the user names for their own scenes): includes and
asset paths that escape it are refused before MuJoCo reads anything.
"""

from __future__ import annotations

import functools
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import contextlib
import io

import jax
import mujoco

# mujoco.mjx prints "Failed to import mujoco_warp" on stdout when the optional
# warp backend is absent; we do not use it, so keep the console clean.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

ENVS_XML = Path(os.environ.get("SKILL_MJX_ENVS_XML", Path(__file__).resolve().parents[3] / "envs_xml"))

_PATH_ATTRS = ("file", "meshdir", "texturedir", "assetdir", "filename")


class UnsafeSceneError(ValueError):
    """An MJCF file includes or references a file outside its allowed folder."""


def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def check_scene(xml_path: Path, root: Path) -> None:
    """Refuse an MJCF whose includes or asset paths leave `root` (recursively)."""
    xml_path = Path(xml_path)
    if not _inside(xml_path, root):
        raise UnsafeSceneError(f"scene {xml_path} lies outside its folder {root}")
    if not xml_path.is_file():
        raise FileNotFoundError(f"scene file not found: {xml_path}")
    tree = ET.parse(xml_path)
    for el in tree.iter():
        for attr in _PATH_ATTRS:
            value = el.get(attr)
            if value is None:
                continue
            target = Path(value) if os.path.isabs(value) else xml_path.parent / value
            if not _inside(target, root):
                raise UnsafeSceneError(
                    f"scene {xml_path.name}: <{el.tag} {attr}=\"{value}\"> points outside {root}"
                )
            if el.tag == "include":
                check_scene(target, root)


@functools.lru_cache(maxsize=None)
def load_model(name: str, root: str | None = None) -> mujoco.MjModel:
    """Load `root/name` (default root: envs_xml/) after checking it is self-contained."""
    base = Path(root) if root is not None else ENVS_XML
    path = base / name
    check_scene(path, base)
    return mujoco.MjModel.from_xml_path(str(path))


# `mjx.step` under jit, the model an argument: jit keeps the traced step per model structure (the
# Model's static fields) and Data shapes, so a process traces MJX's step once per scene, however
# many programs hold it (a learner's chunk and its evaluator, a sweep's, every env made of one
# scene), instead of once per program; it is the largest part of tracing a point-mass chunk. Inside
# an outer jit it is a nested call that XLA inlines: the compiled programs compute the same.
mjx_step = jax.jit(mjx.step)


def physics_step(model: mjx.Model, data: mjx.Data, ctrl: jax.Array, substeps: int) -> mjx.Data:
    """Apply `ctrl` and advance `substeps` physics steps."""
    data = data.replace(ctrl=ctrl)

    def body(_, d):
        return mjx_step(model, d)

    return jax.lax.fori_loop(0, substeps, body, data)
