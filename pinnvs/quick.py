"""Quick mode: notebooks and experiments shrink their data and runs under test.

``PINNVS_QUICK=1`` (set by ``make test``) selects small data and short runs; unset or ``0``
means full size (``make reproduce``). ``make book`` also builds in quick mode by default
(see the Makefile); chapters say which numbers change at full size.
"""
from __future__ import annotations

import os

__all__ = ["quick_mode", "pick"]


def quick_mode() -> bool:
    """True when ``PINNVS_QUICK`` is set to anything but ``""``/``"0"``."""
    return os.environ.get("PINNVS_QUICK", "0") not in ("", "0")


def pick(quick, full):
    """``quick`` in quick mode, else ``full`` (e.g. ``n = pick(200, 4000)``)."""
    return quick if quick_mode() else full
