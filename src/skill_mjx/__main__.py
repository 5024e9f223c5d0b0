import sys

from skill_mjx.cli import main

sys.exit(main())
