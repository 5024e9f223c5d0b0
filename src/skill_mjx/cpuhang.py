"""The MJX CPU hang (docs/reliability.md): on the CPU, MJX programs of ``CPU_ARM_ENVS_HANG`` or more arm envs
have hung (session 38: never finished their first chunk; ``bench/mjx_cpu_hang.py`` reproduces it with MJX and JAX
alone). What is at risk, the warning that names it, and how many groups keep an evaluation's envs below it."""

from __future__ import annotations

import jax

CPU_ARM_ENVS_HANG = 256  # arm envs in one program from which MJX has hung on the CPU


def cpu_hang_arm(env, envs_in_program: int):
    """The arm env (also under a transfer's skill env, found through ``.env``) when `envs_in_program` of its
    envs are to run in one program on the CPU, at or past `CPU_ARM_ENVS_HANG`; else None."""
    from skill_mjx.envs.arm import ArmEnv

    inner = env
    while not isinstance(inner, ArmEnv) and hasattr(inner, "env"):
        inner = inner.env
    hangs = isinstance(inner, ArmEnv) and envs_in_program >= CPU_ARM_ENVS_HANG and jax.default_backend() == "cpu"
    return inner if hangs else None


def cpu_hang_warning(env, envs_in_program: int) -> str | None:
    """A one-line warning when `cpu_hang_arm` finds the program at risk; else None."""
    if (arm := cpu_hang_arm(env, envs_in_program)) is None:
        return None
    return (f"warning: {envs_in_program:,} envs of the arm task {arm.name} in one program on the CPU; MJX programs "
            f"of {CPU_ARM_ENVS_HANG} or more arm envs have hung in their first chunk on a CPU "
            "(docs/reliability.md): use fewer envs here, or a GPU")


def cpu_hang_groups(env, envs_in_program: int) -> int:
    """Into how many equal groups, run one after another, `envs_in_program` envs are split so that no group
    reaches `CPU_ARM_ENVS_HANG` where `cpu_hang_arm` finds them at risk (the fewest that divide them); else 1."""
    if cpu_hang_arm(env, envs_in_program) is None:
        return 1
    return next(g for g in range(2, envs_in_program + 1)
                if envs_in_program % g == 0 and envs_in_program // g < CPU_ARM_ENVS_HANG)
