"""Lazy imports of the vendors' libraries, with an error that says what to install.

The real drivers import their SDK only when they connect, so that configs validate, the sim
runs and ``ihvs --help`` answers on machines without the hardware libraries.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from ihvs.errors import ConfigError


def require(module_name: str, device: str, package: str) -> ModuleType:
    """Import ``module_name`` or raise ``ConfigError`` naming the pip package that provides it."""
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(
            f"{device} needs the Python module {module_name!r} (package {package}), which cannot be "
            f"imported ({exc}): pip install 'ihvs[hardware]'"
        ) from None
