"""``python -m paradyn_jax.cli`` is the ``paradyn`` command."""

import sys

from . import main

sys.exit(main())
