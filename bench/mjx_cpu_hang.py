#!/usr/bin/env python
"""A reproducer of the CPU hang in docs/reliability.md (*Not covered*): MuJoCo MJX and JAX alone, no skill_mjx.

    python bench/mjx_cpu_hang.py [N]      # N envs, default 256; run under `timeout`, it may never return

Loads envs_xml/arm_springwall.xml, builds N envs' `mjx.Data`, then runs, jitted, (a) one vmapped `mjx.step`
and (b) a `lax.scan` of 10 control steps, each a `fori_loop` of 4 vmapped `mjx.step`s (the shape of every arm
task's step). Session 38, on a 2-core CPU with jax/jaxlib 0.10.2 and mujoco-mjx 3.17.0: at 256 envs (a) returns
in ~30 s and (b) never does (500 s timeout; every thread idle, the main thread in `block_until_ready`); at
128 envs (b) returns. Not seen on the GPU.
"""

import sys
import time
from pathlib import Path

import jax
import mujoco
from mujoco import mjx


def main(n: int) -> None:
    m = mujoco.MjModel.from_xml_path(str(Path(__file__).resolve().parents[1] / "envs_xml" / "arm_springwall.xml"))
    mx = mjx.put_model(m)
    data = jax.vmap(lambda _: mjx.make_data(mx))(jax.numpy.arange(n))
    vstep = jax.vmap(lambda d: mjx.step(mx, d))
    t = time.time()
    jax.block_until_ready(jax.jit(vstep)(data))
    print(f"{n} envs: one vmapped mjx.step done in {time.time() - t:.1f} s", flush=True)

    def run(d):
        body = lambda d, _: (jax.lax.fori_loop(0, 4, lambda _, x: vstep(x), d), None)  # noqa: E731
        return jax.lax.scan(body, d, None, length=10)[0]

    t = time.time()
    jax.block_until_ready(jax.jit(run)(data))
    print(f"{n} envs: a scan of 10 x 4 substeps done in {time.time() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 256)
