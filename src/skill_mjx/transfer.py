"""Transfer (paper §5, §6.2): frozen skills + a learned controller over z.

The pretrained policy π(a|s,z) and its observation statistics are frozen
and closed over by `SkillEnv`, a macro-step env whose action is the
controller's choice of z: each macro step holds z for ``z_period`` steps of
the transfer task while the frozen policy acts with its mean action, and
returns the summed task reward. The controller f(z|x) is then learned with
the same compiled learner (`make_train_step`) as a flat agent
(``embedding="none"``): its squashed-Gaussian "action" u ∈ [-1, 1]^k is
mapped to z, and its critic is Q(x, z). x is the transfer task's
observation plus its controller-only extras (e.g. a phase flag).

Methods (DESIGN "Transfer"):
* ``ours`` / ``noinference`` — u is mapped affinely onto the box that holds
  the pretrained Gaussian embeddings (every task's mean ± 3 std), or onto
  (0, 1) for the Bernoulli embedding;
* ``taskid`` — the skills were pretrained on π(a|s,t) with one-hot t; z is
  a relaxed task id, softmax(5·u) over the T pretraining tasks;
* ``scratch`` — no skills: a flat policy on the transfer task (per step),
  seeing the same x.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from skill_mjx import networks as nw
from skill_mjx.envs import State
from skill_mjx.losses import Networks
from skill_mjx.metrics import write_json

METHODS = ("ours", "scratch", "taskid", "noinference")
TASKID_LOGIT_SCALE = 5.0


@dataclasses.dataclass(frozen=True)
class Skills:
    """The frozen pieces of a pretraining run."""

    nets: Networks
    policy: Any  # policy params
    embedding: Any  # embedding params
    norm: nw.RunningStats
    inference: Any = None  # inference params (for analysis; not used by the controller)


def skill_arrays(skills: Skills):
    """What of the frozen skills the controller's programs use: (policy, embedding, observation
    statistics) params, the pytree `SkillEnv.with_arrays` takes (`with_skill_arrays` is the inverse)."""
    return (skills.policy, skills.embedding, skills.norm)


def with_skill_arrays(skills: Skills, arrays) -> Skills:
    """`skills` over other (e.g. traced) arrays of `skill_arrays`' structure; the inference network,
    which no controller program uses, dropped."""
    policy, embedding, norm = arrays
    return dataclasses.replace(skills, policy=policy, embedding=embedding, norm=norm, inference=None)


def z_map(skills: Skills):
    """(action_size, u ↦ z) for the controller over the skills' embedding space."""
    spec = skills.nets.spec
    if spec.kind == "taskid":
        return skills.nets.num_tasks, lambda u: jax.nn.softmax(TASKID_LOGIT_SCALE * u, axis=-1)
    if spec.kind == "bernoulli":
        return spec.dim, lambda u: 0.5 * (u + 1.0)
    if spec.kind == "gaussian":
        dists = skills.nets.embed(skills.embedding, jnp.arange(skills.nets.num_tasks))
        std = jnp.exp(dists.log_std)
        lo = jnp.min(dists.mean - 3.0 * std, axis=0)
        hi = jnp.max(dists.mean + 3.0 * std, axis=0)
        centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        return spec.dim, lambda u: centre + half * u
    raise ValueError(f"skills with embedding {spec.kind!r} cannot be transferred")


def _x(env, state: State) -> jax.Array:
    if getattr(env, "extras_size", 0):
        return jnp.concatenate([state.obs, state.info["extras"]], -1)
    return state.obs


class ExtrasEnv:
    """The transfer task with its extras appended to the observation (for ``scratch``)."""

    def __init__(self, env):
        self.env = env
        self.name, self.action_size, self.num_tasks = env.name, env.action_size, env.num_tasks
        self.task_names, self.episode_length = env.task_names, env.episode_length
        self.obs_size = env.obs_size + getattr(env, "extras_size", 0)

    def reset(self, key, task=None):
        s = self.env.reset(key, task)
        return s.replace(obs=_x(self.env, s))

    def step(self, state, action):
        inner = self.env.step(state.replace(obs=state.obs[: self.env.obs_size]), action)
        return inner.replace(obs=_x(self.env, inner))


class SkillEnv:
    """Macro-step env over frozen skills: action u ↦ z, held for ``z_period`` steps."""

    def __init__(self, env, skills: Skills, z_period: int):
        if z_period <= 0:
            raise ValueError(f"transfer z_period must be positive, got {z_period}")
        self.env, self.skills, self.z_period = env, skills, int(z_period)
        self.action_size, self._to_z = z_map(skills)
        self.name, self.num_tasks, self.task_names = env.name, 1, env.task_names
        self.obs_size = env.obs_size + getattr(env, "extras_size", 0)
        self.episode_length = -(-env.episode_length // self.z_period)
        self.steps_per_action = self.z_period  # budgets and rates count task steps

    def arrays(self):
        """The frozen skills' arrays (`skill_arrays`): compiled programs take them as an argument
        (`learner.make_train_step`, `evaluation.compile_evaluator`), so transfers of checkpoints
        of the same shapes share their programs."""
        return skill_arrays(self.skills)

    def with_arrays(self, arrays) -> "SkillEnv":
        """This env over other (e.g. traced) skill arrays of the same structure."""
        return SkillEnv(self.env, with_skill_arrays(self.skills, arrays), self.z_period)

    def skill_action(self, obs: jax.Array, z: jax.Array) -> jax.Array:
        """The frozen policy's mean action for z."""
        mean, _ = self.skills.nets.policy.apply(self.skills.policy, self.skills.norm.normalize(obs), z)
        return jnp.tanh(mean)

    def _wrap(self, inner: State, reward, metrics) -> State:
        return State(
            pipeline_state=inner.pipeline_state, obs=_x(self.env, inner), reward=reward, done=inner.done,
            metrics=metrics, info={"task": jnp.zeros((), jnp.int32), "inner": inner},
        )

    def reset(self, key, task=None):
        inner = self.env.reset(key, None)
        return self._wrap(inner, jnp.zeros((), jnp.float32), {k: jnp.zeros_like(v) for k, v in inner.metrics.items()})

    def step(self, state: State, action: jax.Array) -> State:
        """`z_period` task steps under z = the action's map: the reward their sum, success the last
        step's, and the task's other per-step metrics (the arm's grasped, goal_distance, ...) their
        mean over the macro step, so the log's env/<name> (a mean over macro steps) is the per-task-step
        mean a scratch run over the same task logs."""
        z = self._to_z(action)

        def body(inner, _):
            nxt = self.env.step(inner, self.skill_action(inner.obs, z))
            return nxt, (nxt.reward, nxt.metrics)

        inner, (rew, mets) = jax.lax.scan(body, state.info["inner"], None, length=self.z_period)
        metrics = {k: v[-1] if k == "success" else jnp.mean(v, axis=0) for k, v in mets.items()}
        return self._wrap(inner, jnp.sum(rew), metrics)


# ------------------------------------------------------------------ the driver


def load_skills(run_dir):
    """Restore a pretraining run's (or a skills export's, `skill_mjx.export`) frozen pieces:
    (Skills, its Config)."""
    from skill_mjx.export import restore_params

    learner, params, norm, cfg, _ = restore_params(run_dir)
    return Skills(learner.nets, params.policy, params.embedding, norm, params.inference), cfg


def check_method(method: str, pre_cfg) -> None:
    """The pretraining run must be the one the method asks for."""
    from skill_mjx.config import ConfigError

    if method not in METHODS:
        raise ConfigError(f"unknown transfer method {method!r}; choose one of {', '.join(METHODS)}")
    if pre_cfg is None:
        return
    kind, alpha2 = pre_cfg.embedding, pre_cfg.alpha2
    if method == "taskid" and kind != "taskid":
        raise ConfigError(f"METHOD=taskid needs skills pretrained with embedding=taskid, this checkpoint has {kind!r}")
    if method in ("ours", "noinference") and kind not in ("gaussian", "bernoulli"):
        raise ConfigError(f"METHOD={method} needs a Gaussian or Bernoulli embedding, this checkpoint has {kind!r}")
    if method == "noinference" and alpha2 != 0:
        raise ConfigError(f"METHOD=noinference needs skills pretrained with alpha2=0, this checkpoint has alpha2={alpha2}")
    if method == "ours" and alpha2 == 0:
        raise ConfigError("METHOD=ours needs skills pretrained with alpha2>0 (alpha2=0 is the noinference baseline)")


def transfer_env(family: str, method: str, skills: Skills | None, z_period: int):
    """The env the transfer learner trains on."""
    from skill_mjx import envs

    env = envs.make(family, stage="transfer")
    if method == "scratch":
        return ExtrasEnv(env)
    return SkillEnv(env, skills, z_period)


def _skills_for(family: str, method: str, ckpt):
    """(Skills, pretraining Config) of `ckpt` for `method` on `family`, checked; (None, None) for scratch.
    Raises ConfigError naming what does not match."""
    from skill_mjx.config import ConfigError

    check_method(method, None)
    if method == "scratch":
        return None, None
    if not ckpt:
        raise ConfigError(f"METHOD={method} needs CKPT=<pretraining run folder>")
    skills, pre_cfg = load_skills(ckpt)
    check_method(method, pre_cfg)
    pre_family = {t: f for f, (t, _) in _families().items()}.get(pre_cfg.task, pre_cfg.task)
    if pre_family != family:
        raise ConfigError(f"checkpoint {ckpt} was pretrained on {pre_cfg.task!r} (family {pre_family!r}), not on family {family!r}")
    return skills, pre_cfg


def _transfer_info(family: str, method: str, ckpt, z_period: int) -> dict:
    """transfer.json: what the run is, for `skill_mjx.load`, `make plot` and `make eval`."""
    return {"family": family, "method": method, "ckpt": None if ckpt is None else str(ckpt),
            "z_period": 1 if method == "scratch" else z_period}


def _controller_config(config, family: str):
    """(the transfer learner's config, the controller's z period): the family's transfer task,
    no embedding (the controller is a flat agent), z_period default 10 steps."""
    from skill_mjx.envs import resolve

    return config.replace(embedding="none", z_period=0, task=resolve(family, stage="transfer")), config.z_period or 10


def run_transfer(config, family: str, method: str, ckpt: str | None, **train_kw):
    """Train the controller (or, for ``scratch``, a flat policy) on `family`'s transfer task.

    `config` holds the transfer learner's settings; its ``z_period`` is the
    controller's period (default 10 steps) and its embedding is forced to
    ``none``.
    """
    from skill_mjx.train import train

    cfg, z_period = _controller_config(config, family)
    skills, _ = _skills_for(family, method, ckpt)
    result = train(cfg, env=transfer_env(family, method, skills, z_period), **train_kw)
    if result.run_dir is not None:
        write_json(Path(result.run_dir) / "transfer.json", _transfer_info(family, method, ckpt, z_period))
    return result, skills


def is_sweep_dir(path) -> bool:
    """Whether `path` is a sweep folder (or a sweep's export): ``points/`` and no checkpoints of its own."""
    return (Path(path) / "points").is_dir() and not (Path(path) / "checkpoints").is_dir()


def sweep_ckpts(path) -> list[Path]:
    """The run folders of a pretraining sweep (`<sweep>/points/<i>`, in point order)."""
    from skill_mjx.config import ConfigError

    points = Path(path) / "points"
    dirs = sorted((d for d in points.iterdir() if d.is_dir() and d.name.isdigit()), key=lambda d: int(d.name)) if points.is_dir() else []
    if not dirs:
        raise ConfigError(f"{path} is not a sweep folder (no points/<i> run folders)")
    return dirs


def run_transfer_sweep(config, family: str, method: str, ckpts: list | None = None, seeds: list[int] | None = None,
                       write: bool = True, verbose: bool = True):
    """Transfer several pretraining runs (or, for ``scratch``, several seeds) as ONE vmapped program.

    Point i trains a controller over the skills of ``ckpts[i]`` with seed ``seeds[i]`` (default:
    ``config.seed + i``); the frozen skills differ per point but share one compile (they enter the
    vmapped program as arrays, `sweep.run_points`). Every point is a transfer run folder
    (``points/<i>`` with ``transfer.json``), so `make plot` and `make eval` read them as runs.
    The pretraining runs must share their network shapes (e.g. the seeds of one pretraining sweep).
    Returns (sweep folder or None, per-point summaries, the final controller states stacked over points).
    """
    from skill_mjx.config import ConfigError
    from skill_mjx.sweep import run_points

    base, z_period = _controller_config(config, family)
    check_method(method, None)
    if config.devices != 1:
        raise ConfigError(f"a transfer sweep is one vmapped program on one device; remove devices={config.devices}")
    if method == "scratch":
        if ckpts:
            raise ConfigError("METHOD=scratch trains without skills: give seeds, not checkpoints")
        n = len(seeds) if seeds else 1
        ckpts = [None] * n
    elif not ckpts:
        raise ConfigError(f"METHOD={method} needs the pretraining runs to transfer (CKPT=<sweep folder or run folders>)")
    seeds = list(seeds) if seeds else [config.seed + i for i in range(len(ckpts))]
    if len(seeds) != len(ckpts):
        raise ConfigError(f"{len(seeds)} seeds for {len(ckpts)} pretraining runs; give one seed per run")
    skills = [_skills_for(family, method, c)[0] for c in ckpts]
    env0 = transfer_env(family, method, skills[0], z_period)
    if method == "scratch":
        extras = None
    else:
        for c, sk in zip(ckpts, skills):
            if sk.nets != skills[0].nets:
                raise ConfigError(f"pretraining run {c} has other networks than {ckpts[0]}; a transfer sweep needs one shape")
        extras = jax.tree.map(lambda *xs: jnp.stack(xs), *[skill_arrays(sk) for sk in skills])

    def env_of(ex):
        return env0 if ex is None else env0.with_arrays(ex)

    configs = [base.replace(seed=int(s)) for s in seeds]
    points = [{"seed": int(s), "ckpt": None if c is None else str(c)} for s, c in zip(seeds, ckpts)]
    files = [{"transfer.json": _transfer_info(family, method, c, z_period)} for c in ckpts]
    name = base.run_name or f"transfer-{family}-{method}-sweep-{time.strftime('%Y%m%d-%H%M%S')}"
    return run_points(base, configs, points, env_of, extras, name, write=write, verbose=verbose, point_files=files)


def _families():
    from skill_mjx.envs import FAMILIES

    return FAMILIES
