"""``python -m bench.model.paper``."""
from bench.model.paper import main

raise SystemExit(main())
