"""``python -m bench.cli``: the same program as the ``bench`` script."""
import sys

from bench.cli import install_early_handlers

install_early_handlers()

from bench.cli import main  # noqa: E402

sys.exit(main())
