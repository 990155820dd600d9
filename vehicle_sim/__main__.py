"""``python -m vehicle_sim``: same as ``heliform vehicle``."""

from .cli import main

raise SystemExit(main())
