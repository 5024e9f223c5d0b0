import os

# One compile cache for the whole test session (CI on 2 cores compiles slowly).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

# Longest files first: pytest-xdist (--dist loadfile) hands out files in collection order, so a
# long file collected last would run alone at the end on one worker.
_FIRST = ("test_faults.py", "test_pipeline.py", "test_arm_envs.py", "test_parallel.py", "test_api.py",
          "test_end_to_end.py", "test_learner.py", "test_checkpoint.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(_FIRST)))  # stable: order within a file kept
