"""Model files: weights in safetensors, everything needed to use them correctly in its header.

A checkpoint is one ``.safetensors`` file. The tensors are the network weights; the header's
metadata holds, under the key ``ihvs``, a JSON document with the format and version, the method,
the resolved model config, the product name and config, the camera serials and colour modes,
the crop regions, where the training data came from, and a SHA-256 of the weights.

safetensors rather than pickle: loading a file never runs code from it. The digest catches
corruption inside the tensor data, which safetensors itself does not check. Any failure to read
a file (missing, truncated, corrupt, foreign, from another version) is a ``CheckpointError``
with a plain message, never a traceback from inside a library.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch

from ihvs.config import CAMERA_ROLES, CellConfig, ProductConfig
from ihvs.crop import crop_key
from ihvs.errors import CheckpointError, ConfigError

FORMAT = "ihvs-model"
VERSION = 1
METADATA_KEY = "ihvs"
# Product settings that do not change what the cameras see or where the goal lies; a model
# stays valid when only these change. Crops are compared per camera, separately.
_PRODUCT_IGNORED = ("crops", "supply", "mass_kg")
_OWN_KEYS = ("format", "version", "sha256")


def weights_digest(tensors: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name].detach().contiguous().cpu()
        digest.update(name.encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def save_checkpoint(path: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> Path:
    """Write ``tensors`` and ``meta`` atomically (a crash never leaves half a model file).
    ``meta`` may be the document of a file read before: the keys this function owns (format,
    version, digest) are written anew."""
    from safetensors.torch import save

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {name: t.detach().contiguous().cpu() for name, t in tensors.items()}
    kept = {k: v for k, v in meta.items() if k not in _OWN_KEYS}
    document = {"format": FORMAT, "version": VERSION, **kept, "sha256": weights_digest(tensors)}
    tmp = path.with_name(f".{path.name}.partial")
    # Written by us rather than by safetensors' save_file, which leaves the file readable by its
    # owner only; a model is meant to be shared.
    tmp.write_bytes(save(tensors, metadata={METADATA_KEY: json.dumps(document, sort_keys=True)}))
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The weights and the metadata document of a checkpoint; ``CheckpointError`` if unusable."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such model file (train one with 'ihvs train')")
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except Exception as exc:  # noqa: BLE001  (whatever the parser raises: the file is not usable)
        raise CheckpointError(f"{path}: not a readable model file ({type(exc).__name__}: {exc}); it may be truncated or corrupt") from None
    if METADATA_KEY not in header:
        raise CheckpointError(f"{path}: a safetensors file, but not an ihvs model (no '{METADATA_KEY}' metadata)")
    try:
        document = json.loads(header[METADATA_KEY])
    except ValueError:
        raise CheckpointError(f"{path}: the model's metadata is corrupt (not JSON)") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an ihvs model file")
    if document.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: model format version {document.get('version')}; this ihvs reads version {VERSION}: retrain with 'ihvs train'"
        )
    if weights_digest(tensors) != document.get("sha256"):
        raise CheckpointError(f"{path}: the weights do not match their checksum: the file is corrupt; retrain or restore it")
    return tensors, document


def check_compatible(document: dict[str, Any], cell: CellConfig, product: ProductConfig, source: str = "model") -> None:
    """Refuse a model trained for another product, other cameras, colour modes or crops.

    ``document`` is a checkpoint's metadata. Raises ``CheckpointError`` naming every change.
    """
    missing = [key for key in ("product_name", "product", "cameras", "crops") if key not in document]
    missing += [f"{key}.{role}" for key in ("cameras", "crops") for role in CAMERA_ROLES if role not in document.get(key, {})]
    if missing:
        raise CheckpointError(f"{source}: the model file lacks {', '.join(missing)}: it was not written by 'ihvs train'")
    changes = []
    trained_product = document.get("product_name")
    if trained_product != product.name:
        raise CheckpointError(f"{source} was trained for product {trained_product!r}, not {product.name!r}: use that product's model")
    for role in CAMERA_ROLES:
        camera = getattr(cell.cameras, role)
        trained = document["cameras"][role]
        trained_key = crop_key(trained["serial"], trained["width"], trained["height"])
        key = crop_key(camera.serial, camera.width, camera.height)
        if trained["serial"] != camera.serial:
            changes.append(f"{role} camera serial {trained['serial']} -> {camera.serial}")
        if (trained["width"], trained["height"]) != (camera.width, camera.height):
            changes.append(f"{role} colour mode {trained['width']}x{trained['height']} -> {camera.width}x{camera.height}")
        try:
            crop = product.crop_for(role, camera.serial, camera.width, camera.height).as_list()
        except ConfigError:
            changes.append(f"{role} crop: the product has none for {key} (trained with {trained_key})")
            continue
        if crop != list(document["crops"][role]):
            changes.append(f"{role} crop {list(document['crops'][role])} -> {crop}")
    trained_config = {k: v for k, v in document["product"].items() if k not in _PRODUCT_IGNORED}
    current = {k: v for k, v in product.model_dump(mode="json").items() if k not in _PRODUCT_IGNORED}
    changes += [f"product {key} changed" for key in _changed_keys(trained_config, current)]
    if changes:
        raise CheckpointError(f"{source} does not fit this cell and product: " + "; ".join(changes) + ": retrain with 'ihvs train'")


def _changed_keys(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        found = []
        for key in sorted(set(old) | set(new)):
            found += _changed_keys(old.get(key), new.get(key), f"{prefix}.{key}" if prefix else key)
        return found
    return [] if old == new else [prefix]
