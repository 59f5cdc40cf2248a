"""``python -m fake_robot``: the ``kst-fake-robot`` program."""

import sys

from fake_robot.cli import main

sys.exit(main())
