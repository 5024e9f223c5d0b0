"""The skill-space explorer: skill-count grouping on hand-made KL matrices, and its outputs on
the tiny point-mass run of tests/test_api.py (trajectories, interpolation, videos, skills.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

import test_api
from skill_mjx import explore

BIG = 5.0


def test_duplicate_tasks_are_one_skill():
    # pointmass-4task-dup: tasks 0 and 2 are the same task, so their embeddings coincide
    kl = np.full((4, 4), BIG)
    np.fill_diagonal(kl, 0.0)
    kl[0, 2], kl[2, 0] = 0.01, 0.03
    assert explore.skill_groups(kl) == [[0, 2], [1], [3]]


def test_single_linkage_chains_and_the_threshold_is_strict():
    kl = np.array([[0.0, 0.05, 0.5], [0.05, 0.0, 0.05], [0.5, 0.05, 0.0]])
    assert explore.skill_groups(kl) == [[0, 1, 2]]  # 0~1, 1~2, so 0 and 2 share a skill too
    assert explore.skill_groups(kl, threshold=0.05) == [[0], [1], [2]]  # below, not at, the threshold
    assert explore.skill_groups(np.zeros((1, 1))) == [[0]]


def test_kl_is_symmetrised_before_grouping():
    kl = np.array([[0.0, 0.05], [0.3, 0.0]])  # ½(0.05 + 0.3) = 0.175
    np.testing.assert_allclose(explore.symmetrised_kl(kl), [[0.0, 0.175], [0.175, 0.0]])
    assert explore.skill_groups(kl, 0.1) == [[0], [1]]
    assert explore.skill_groups(kl, 0.2) == [[0, 1]]


def test_non_finite_kl_never_links():
    kl = np.array([[0.0, np.nan, 0.0], [np.nan, 0.0, np.inf], [0.0, np.inf, 0.0]])
    assert explore.skill_groups(kl) == [[0, 2], [1]]


@pytest.fixture(scope="module")
def explored(tmp_path_factory):
    run = test_api.tiny_model(tmp_path_factory)  # the loaded run (a run folder works the same)
    out = tmp_path_factory.mktemp("explore")
    return run, out, explore.explore(run, out, samples=2, grid=2, k=3, z="0.1,0.2,0.3", width=64, height=48,
                                     steps=12)


def test_explorer_outputs_exist_and_are_not_empty(explored):
    run, out, res = explored
    for name in ("trajectories.png", "interpolation.png", "skills.json", "explore.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert Image.open(out / "trajectories.png").size[0] > 100
    assert [f.name for f in res["files"]][:3] == ["skills.json", "trajectories.png", "interpolation.png"]
    assert json.loads((out / "explore.json").read_text())["z"] == pytest.approx([0.1, 0.2, 0.3])
    videos = [f for f in res["files"] if f.suffix == ".gif"]
    if not videos:  # no headless GL here: the explorer says so and skips the videos
        pytest.skip("no headless OpenGL context: videos skipped")
    assert [v.name for v in videos] == ["z.gif", "interpolation.gif"]
    z_gif, strip_gif = Image.open(out / "z.gif"), Image.open(out / "interpolation.gif")
    assert z_gif.size == (64, 48) and z_gif.n_frames > 1
    assert strip_gif.n_frames > z_gif.n_frames  # three skills in turn


def test_skill_count_report_matches_the_embedding(explored):
    run, out, res = explored
    report = json.loads((out / "skills.json").read_text())
    assert report["num_tasks"] == 2 and report["threshold_nats"] == explore.DEFAULT_THRESHOLD
    kl = np.asarray(report["kl"])
    assert kl.shape == (2, 2) and np.allclose(np.diag(kl), 0.0, atol=1e-5)
    groups = explore.skill_groups(kl)
    assert report["distinct_skills"] == len(groups)
    assert sorted(n for g in report["groups"] for n in g) == ["left", "right"]
    assert "distinct skill" in explore.format_skill_count(report)


def test_bad_z_is_refused():
    with pytest.raises(SystemExit, match="3 values"):
        explore.parse_z("0.1,0.2", 3, "--z")
    with pytest.raises(SystemExit, match="comma-separated"):
        explore.parse_z("0.1,x,0", 3, "--z0")
    np.testing.assert_array_equal(explore.parse_z("1,2,3", 3, "--z"), [1, 2, 3])
