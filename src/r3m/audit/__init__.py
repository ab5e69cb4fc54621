"""Audit a preference data set: :func:`audit` returns an :class:`AuditResult` (see
:mod:`r3m.audit.api`). Both load on first use, so ``r3m``'s command line starts without
torch."""

from __future__ import annotations

from typing import Any

__all__ = ["AuditResult", "audit"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from r3m.audit import api  # lazy: torch

        return getattr(api, name)
    raise AttributeError(f"module 'r3m.audit' has no attribute {name!r}")
