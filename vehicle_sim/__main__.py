"""``python -m vehicle_sim``: same as ``heliform vehicle``.

As a process of its own (how fleets start vehicles), the vehicle keeps numba from importing SciPy: numba
imports it only to check its version, the vehicle's kernels call nothing of it, and it costs ~15 MiB of
RSS per vehicle process. (Not done in :func:`vehicle_sim.cli.main`, which may run inside a process that
needs SciPy.)
"""

import sys

sys.modules.setdefault("scipy", None)  # type: ignore[arg-type]  # "import scipy" raises ImportError

from .cli import main  # noqa: E402

raise SystemExit(main())
