"""The host-side training loop: build, run compiled chunks, evaluate, log.

Only logging, evaluation and files happen here; all training work is inside
`Learner.step` (one compiled chunk of ``chunk_iters`` iterations).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np
import yaml

from skill_mjx import envs
from skill_mjx.config import Config
from skill_mjx.evaluation import make_evaluator
from skill_mjx.learner import Learner, TrainState, hparams_from, make_train_step
from skill_mjx.metrics import MetricsWriter, Progress, to_python


@dataclasses.dataclass
class RunResult:
    learner: Learner
    state: TrainState
    history: list[dict]
    evals: list[dict]
    run_dir: Path | None


def _per_task(sums, counts):
    return [float(s / c) if c > 0 else None for s, c in zip(sums, counts)]


def make_run_dir(config: Config) -> Path:
    name = config.run_name or f"{config.task}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(config.run_dir) / name
    run_dir.mkdir(parents=True, exist_ok=False)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    return run_dir


def train(config: Config, *, write: bool = True, verbose: bool = True, num_chunks: int | None = None) -> RunResult:
    """Train `config` to ``total_env_steps`` (or `num_chunks` chunks).

    Everything that can fail on bad input (task name, sizes) fails before a
    run folder is created.
    """
    env = envs.make(config.task)
    learner = make_train_step(config, env)
    episode_length = config.episode_length or env.episode_length
    evaluate = jax.jit(make_evaluator(learner.nets, env, episode_length, config.eval_episodes, config.eval_samples))
    run_dir = make_run_dir(config) if write else None
    writer = MetricsWriter(run_dir) if write else None
    eval_writer = MetricsWriter(run_dir, "eval") if write else None

    state = learner.init(jax.random.PRNGKey(config.seed), hparams_from(config))
    per_chunk = learner.env_steps_per_chunk
    n_chunks = num_chunks if num_chunks is not None else max(1, -(-config.total_env_steps // per_chunk))
    eval_period = max(1, config.eval_every // per_chunk) if config.eval_every else n_chunks
    progress = Progress(n_chunks * per_chunk, env.task_names)
    history, evals = [], []
    eval_key = jax.random.PRNGKey(10_000 + config.seed)
    last_eval = ""
    for c in range(n_chunks):
        t0 = time.perf_counter()
        state, m = learner.step(state)
        m = jax.device_get(m)
        dt = time.perf_counter() - t0
        steps = (c + 1) * per_chunk
        record = {
            "env_steps": steps,
            "updates": int(state.updates),
            "chunk_seconds": dt,
            "env_steps_per_s": per_chunk / dt,
            "return": _per_task(m["return_sum"], m["episodes"]),
            "success": _per_task(m["success_sum"], m["episodes"]),
            **{k: v for k, v in m.items() if k not in ("return_sum", "success_sum")},
        }
        record = to_python(record)
        history.append(record)
        if writer:
            writer.write(record)
        if (c + 1) % eval_period == 0 or c + 1 == n_chunks:
            ev = jax.device_get(evaluate(state.params, state.norm, eval_key))
            ev_record = to_python({"env_steps": steps, "success": ev["success"], "return": ev["return"]})
            evals.append(ev_record)
            if eval_writer:
                eval_writer.write(ev_record)
            last_eval = "eval success " + " ".join(f"{s:.2f}" for s in ev_record["success"])
        if verbose:
            progress.report(steps, record["env_steps_per_s"] if c else 0.0, record["return"], record["success"], last_eval)
    return RunResult(learner, state, history, evals, run_dir)


def final_success(result: RunResult) -> np.ndarray:
    return np.asarray(result.evals[-1]["success"])
