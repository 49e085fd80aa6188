"""``python -m mjx_mppi.cli``: the ``mjx-mppi`` command."""

import sys

from mjx_mppi.cli._main import console_main

sys.exit(console_main())
