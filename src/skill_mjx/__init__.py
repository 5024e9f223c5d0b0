"""skill_mjx: learning an embedding space for transferable robot skills on MuJoCo MJX."""

__version__ = "0.1.0"


def __getattr__(name):
    # `skill_mjx.load` without importing JAX and MuJoCo at `import skill_mjx`
    if name == "load":
        from skill_mjx.api import load

        return load
    raise AttributeError(f"module 'skill_mjx' has no attribute {name!r}")
