"""End-to-end: the learner must learn the point mass well above a random policy."""

import jax
import numpy as np

from skill_mjx import envs
from skill_mjx.config import load
from skill_mjx.evaluation import evaluate_random
from skill_mjx.cli import EXPERIMENTS
from skill_mjx.train import train


def test_pointmass_4goal_learns_well_above_random():
    cfg = load(EXPERIMENTS / "pointmass-4goal.yaml", ["total_env_steps=32000", "eval_every=8000", "seed=1"])
    result = train(cfg, write=False, verbose=False)
    env = envs.make(cfg.task)
    random = evaluate_random(env, env.episode_length, jax.random.PRNGKey(0), episodes_per_task=256)
    learned = np.max([e["success"] for e in result.evals], axis=0)  # best evaluation during training
    late_return = np.mean([r["return"][0] for r in result.history[-3:]])
    assert float(random["success"][0]) < 0.15
    assert learned[0] >= 0.5 and learned[0] > 4 * float(random["success"][0]), (learned, random["success"])
    assert late_return > 4 * float(random["return"][0]), (late_return, random["return"])
    assert result.learner.trace_count() == 1
