import os

from helpers import SESSION_ENV

for _name, _value in SESSION_ENV.items():  # before any test file imports jax
    os.environ.setdefault(_name, _value)

# Longest files first: pytest-xdist (--dist loadfile) hands out files in collection order, so a
# long file collected last would run alone at the end on one worker.
_FIRST = ("test_faults.py", "test_pipeline.py", "test_arm_envs.py", "test_parallel.py", "test_api.py",
          "test_end_to_end.py", "test_learner.py", "test_checkpoint.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(_FIRST)))  # stable: order within a file kept
