"""The training methods ``ihvs train --method`` offers, by name.

Each entry names its trainer as ``"module:function"``, imported only when that method is used,
so listing the methods (``ihvs train --help``) needs no torch. A trainer takes an
``ihvs.training.TrainRequest`` and returns an ``ihvs.training.TrainResult``. The baseline of
DESIGN.md section 5 is added here as ``"cfil"`` when it exists.
"""

from __future__ import annotations

import importlib

from ihvs.errors import ConfigError

METHODS = {
    "ihvs": "ihvs.training:train_ihvs",
    "cfil": "ihvs.cfil:train_cfil",  # the baseline (issue 4)
}
DEFAULT_METHOD = "ihvs"


def train(method: str, request):
    """Train with ``method`` (a key of ``METHODS``)."""
    if method not in METHODS:
        raise ConfigError(f"unknown training method {method!r}; known: {', '.join(METHODS)}")
    module_name, _, function = METHODS[method].partition(":")
    return getattr(importlib.import_module(module_name), function)(request)
