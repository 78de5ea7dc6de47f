"""Lab tools: a run's report, its export to MCAP and CSV, the fleet in a browser.

These build on a recorded run (docs/log-format.md) and on ``watch``; the
libraries they need (matplotlib, mcap, textual-serve) are in the ``lab`` extra,
so the console itself stays light. :func:`require` turns a missing one into a
one-line message that names the extra.
"""

from __future__ import annotations

import importlib
from types import ModuleType

LAB_EXTRA = "pip install 'emir-console[lab]'"


class ExtraMissing(RuntimeError):
    """A lab command's library is not installed; the message says how to get it."""


def require(module: str, what: str) -> ModuleType:
    """Import ``module`` for ``what`` (e.g. "report"), or say which extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        raise ExtraMissing(f"{what} needs {top}, in the lab extra: {LAB_EXTRA}") from None
