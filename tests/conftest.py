import os

from helpers import SESSION_ENV

for _name, _value in SESSION_ENV.items():  # before any test file imports jax
    os.environ.setdefault(_name, _value)

from hypothesis import settings  # noqa: E402

# The fuzz tests' examples (test_faults.py): "ci", the default, is derandomised (the same examples every
# run, from a fixed seed), so a CI run cannot fail on a random draw the previous one did not make;
# "explore" draws fresh random examples each run, to look for new failures (`make fuzz`; a failure it
# finds becomes a fixed @example of its test).
settings.register_profile("ci", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Longest files first: pytest-xdist (--dist loadfile) hands out files in collection order, so a
# long file collected last would run alone at the end on one worker.
_FIRST = ("test_faults.py", "test_pipeline.py", "test_arm_envs.py", "test_parallel.py", "test_api.py",
          "test_end_to_end.py", "test_learner.py", "test_checkpoint.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(_FIRST)))  # stable: order within a file kept
