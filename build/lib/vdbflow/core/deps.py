"""Optional dependencies: import one, or raise a :class:`DependencyError` that says how to install it."""

from __future__ import annotations

import importlib

from .errors import DependencyError

__all__ = ["require", "require_pxr"]


def require(module: str, purpose: str, package: str | None = None):
    """Import ``module``; if it is missing, raise ``DependencyError("PURPOSE needs PACKAGE: pip install PACKAGE")``."""
    try:
        return importlib.import_module(module)
    except ImportError:
        package = package or module
        raise DependencyError(f"{purpose} needs {package}: pip install {package}") from None


def require_pxr(purpose: str, *names: str) -> tuple:
    """OpenUSD's modules ``pxr.NAME`` for each name, in order (install hint: usd-core)."""
    return tuple(require(f"pxr.{n}", purpose, "usd-core") for n in names)
