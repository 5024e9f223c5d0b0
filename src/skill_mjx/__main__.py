import os
import sys

from skill_mjx.cli import main, start_processes

started = start_processes(sys.argv[1:])  # jax.distributed, when asked for: before anything uses JAX
if started is not None:
    sys.exit(started)

import skill_mjx.train  # noqa: E402,F401  (the module, for the flag below)

sys.modules["skill_mjx.train"].OWNS_STDERR = True  # this process's stderr is ours (see train._quiet_abandoned_writes)
rc = main()
train = sys.modules.get("skill_mjx.train")  # the module (imported by any command that trains)

if train is not None and train.abandoned_writes():
    # After a failed save (a full disk), orbax's abandoned background writes call back into an
    # event loop that interpreter shutdown has closed, and tensorstore prints each failure past
    # every Python hook. The error line is out and the metrics files are closed: skip the shutdown.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)
sys.exit(rc)
