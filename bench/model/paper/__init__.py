"""The paper checker, beside the model: the seed paper's §2 closed forms with their verdicts
against the matrix model (:mod:`bench.model.paper.forms`) and its Table 1 as printed,
reconstructed and recomputed (:mod:`bench.model.paper.table`). ``python -m bench.model.paper``
(or ``python -m bench.paper``) prints both."""
from bench.model.paper import forms, table
from bench.model.paper.forms import *  # noqa: F401,F403  (the package's public API)
from bench.model.paper.table import *  # noqa: F401,F403

__all__ = [*forms.__all__, *table.__all__, "main"]


def main() -> int:
    """Print the closed-form verdicts, then Table 1 (``python -m bench.paper``)."""
    import sys

    sys.stdout.write(forms.closed_forms_report() + "\n" + table.table_report())
    return 0

