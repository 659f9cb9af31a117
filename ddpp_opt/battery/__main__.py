"""``python -m ddpp_opt.battery SPEC.toml``: see :func:`ddpp_opt.battery.main`."""

import sys

from .run import main

sys.exit(main())
