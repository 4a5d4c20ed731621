"""``python -m bench.paper``: the paper checker, which lives beside the model in
:mod:`bench.model.paper` (this name is kept because the README documents it)."""
from bench.model.paper import *  # noqa: F401,F403
from bench.model.paper import main

if __name__ == "__main__":
    raise SystemExit(main())
