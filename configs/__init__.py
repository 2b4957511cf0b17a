"""The bundled cell and product configs. Installed as ``ihvs.configs``."""

from pathlib import Path

ROOT = Path(__file__).parent


def bundled(kind: str, name: str) -> Path:
    """Path of a bundled config, e.g. ``bundled("cells", "sim")`` or ``bundled("products", "led_package")``."""
    return ROOT / kind / f"{name}.yaml"
