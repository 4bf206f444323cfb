"""The typed configuration tree: every field has a default, a unit, bounds and a description.

Each package declares its sections as pydantic models built from :func:`param`. A run loads the
defaults, overlays a YAML file, then ``section.key=value`` overrides from the command line, and
saves the resolved tree next to its results (:func:`save_config`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from floorhop.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


class Section(BaseModel):
    """Base of every configuration section: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def param(default: Any, description: str, unit: str = "", ge: float | None = None, le: float | None = None, **kw) -> Any:
    """A configuration field with its unit, bounds and description (shown by ``floorhop ... --help-config``)."""
    return Field(default, description=description, ge=ge, le=le, json_schema_extra={"unit": unit}, **kw)


def _set_path(tree: dict, dotted: str, value: Any) -> None:
    node = tree
    keys = dotted.split(".")
    for k in keys[:-1]:
        node = node.setdefault(k, {})
        if not isinstance(node, dict):
            raise ConfigError(f"override {dotted!r}: {k!r} is not a section")
    node[keys[-1]] = value


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _over_defaults(model: type[BaseModel], tree: dict) -> dict:
    """``tree`` with each section it names merged over that section's default: a section whose
    default is not its class's (a ``default_factory`` that sets some fields) keeps those values
    for the fields the file or an override leaves out, at every depth."""
    out = dict(tree)
    for k, v in tree.items():
        f = model.model_fields.get(k)
        if f is None or not isinstance(v, dict) or not (isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)):
            continue
        d = f.get_default(call_default_factory=True)
        if isinstance(d, BaseModel):
            out[k] = _merge(d.model_dump(), v)
    return out


def load_config(model: type[M], path: str | Path | None = None, overrides: list[str] | None = None) -> M:
    """Defaults <- YAML file <- ``a.b=value`` overrides (values parsed as YAML scalars)."""
    tree: dict = {}
    if path is not None:
        p = Path(path)
        try:
            loaded = yaml.safe_load(p.read_text()) or {}
        except OSError as e:
            raise ConfigError(f"{p}: cannot read: {e.strerror}") from None
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f"{p}:{mark.line + 1}" if mark else str(p)
            raise ConfigError(f"{where}: not valid YAML: {getattr(e, 'problem', e)}") from None
        if not isinstance(loaded, dict):
            raise ConfigError(f"{p}: the top level must be a mapping")
        tree = _merge(tree, loaded)
    for ov in overrides or []:
        if "=" not in ov:
            raise ConfigError(f"override {ov!r}: expected section.key=value")
        k, v = ov.split("=", 1)
        _set_path(tree, k.strip(), yaml.safe_load(v))
    try:
        return model.model_validate(_over_defaults(model, tree))
    except ValidationError as e:
        first = e.errors()[0]
        loc = ".".join(str(x) for x in first["loc"])
        src = f"{path}: " if path else ""
        raise ConfigError(f"{src}{loc}: {first['msg']} ({len(e.errors())} error(s))") from None


def save_config(cfg: BaseModel, path: str | Path) -> None:
    """Write the resolved configuration as YAML (atomically) next to a run's results."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(json.loads(cfg.model_dump_json()), sort_keys=False))
    tmp.replace(p)


def describe(model: type[BaseModel], prefix: str = "") -> list[str]:
    """One line per field: dotted name, default, unit, bounds, description."""
    lines = []
    for name, f in model.model_fields.items():
        ann = f.annotation
        key = f"{prefix}{name}"
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            lines += describe(ann, key + ".")
            continue
        extra = f.json_schema_extra or {}
        unit = extra.get("unit", "") if isinstance(extra, dict) else ""
        bounds = " ".join(f"{type(m).__name__.lower()}={getattr(m, type(m).__name__.lower(), '')}" for m in f.metadata)
        lines.append(f"{key} = {f.default!r} {unit} {bounds} : {f.description or ''}".replace("  ", " "))
    return lines
