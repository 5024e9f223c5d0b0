"""skill_mjx: learning an embedding space for transferable robot skills on MuJoCo MJX."""

__version__ = "0.1.0"
