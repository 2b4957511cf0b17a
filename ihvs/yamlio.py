"""Reading YAML config files into validated models, with errors that name file, line and key.

ruamel.yaml rather than PyYAML: the calibration CLI writes crop regions back into product files
and must keep their comments and key order, and its round-trip loader also gives line numbers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar, get_args

from pydantic import BaseModel, ValidationError
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from ihvs.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def read_yaml(path: Path) -> Any:
    """The round-trip document (keeps comments and line numbers)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        with path.open() as f:
            return YAML(typ="rt").load(f)
    except YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None


def write_yaml(path: Path, document: Any) -> None:
    """Write a round-trip document back, atomically (a crash never leaves half a file)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    yaml = YAML(typ="rt")
    yaml.preserve_quotes = True
    with tmp.open("w") as f:
        yaml.dump(document, f)
    tmp.replace(path)


def _line_of(document: Any, loc: tuple) -> int | None:
    """1-based line of the deepest key in ``loc`` that exists in the document."""
    node, line = document, None
    for part in loc:
        lc = getattr(node, "lc", None)
        try:
            if isinstance(part, int) and isinstance(node, list):
                line = lc.item(part)[0] + 1 if lc else line
                node = node[part]
            elif isinstance(node, dict) and part in node:
                line = lc.key(part)[0] + 1 if lc else line
                node = node[part]
            else:
                break
        except (KeyError, IndexError, TypeError, AttributeError):
            break
    return line


def _allowed_keys(model: type[BaseModel], document: Any, loc: tuple) -> list[str] | None:
    """Field names accepted by the mapping that holds ``loc[-1]``, when it can be resolved."""
    current: Any = model
    node = document
    for part in loc[:-1]:
        fields = getattr(current, "model_fields", None)
        if fields is None or part not in fields or not isinstance(node, dict):
            return None
        node = node.get(part)
        current = _model_for(fields[part].annotation, node)
    fields = getattr(current, "model_fields", None)
    return sorted(fields) if fields else None


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in get_args(annotation) for m in _models_in(arg)]


def _model_for(annotation: Any, node: Any) -> type[BaseModel] | None:
    """The model an annotation resolves to for this document node (following ``type`` tags)."""
    candidates = _models_in(annotation)
    if len(candidates) == 1:
        return candidates[0]
    tag = node.get("type") if isinstance(node, dict) else None
    for candidate in candidates:
        field = candidate.model_fields.get("type")
        if field is not None and tag in get_args(field.annotation):
            return candidate
    return None


def format_errors(
    path: Path, document: Any, model: type[BaseModel], error: ValidationError, tags: frozenset[str] = frozenset()
) -> str:
    lines = [f"{path}: invalid config:"]
    for item in error.errors():
        # Discriminated unions put the chosen ``type`` tag into the location: drop it, the user
        # never wrote it as a key.
        loc = tuple(p for p in item["loc"] if not (isinstance(p, str) and p in tags))
        key = ".".join(str(p) for p in loc) or "(top level)"
        line = _line_of(document, loc)
        where = f"line {line}, " if line else ""
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            allowed = _allowed_keys(model, document, loc)
            message = "unknown key" + (f"; allowed here: {', '.join(allowed)}" if allowed else "")
        elif item["type"] == "missing":
            message = "required key is missing"
        lines.append(f"  {where}{key}: {message}")
    return "\n".join(lines)


def load_model(path: Path, model: type[M], tags: frozenset[str] = frozenset()) -> M:
    """Validate a YAML file against ``model``; ``tags`` are the ``type`` names of device unions."""
    document = read_yaml(path)
    if document is None:
        raise ConfigError(f"{path}: the file is empty")
    try:
        return model.model_validate(document)
    except ValidationError as exc:
        raise ConfigError(format_errors(Path(path), document, model, exc, tags)) from None
