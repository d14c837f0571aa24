"""Config defaults and typed conversion: the YAML under ``rgbtrack/conf`` is the only place a default lives.

Settings dataclasses declare their fields without defaults and name the YAML node that holds them
(``CONF``); ``from_config`` merges a node (from Hydra, or a plain dict in tests and scripts) over those
defaults and converts each value to its field's type, with a ``ConfigError`` naming the key when it does
not fit. So ``python -m rgbtrack.gen_data n=abc`` says ``n: expected an integer, got 'abc'``.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

from omegaconf import DictConfig, ListConfig, OmegaConf

from rgbtrack.errors import ConfigError

CONF_DIR = Path(__file__).resolve().parent / "conf"


@functools.cache
def _load_yaml(rel: str) -> dict:
    path = CONF_DIR / rel
    if not path.is_file():
        raise ConfigError(f"{path}: config file missing (a broken install?)")
    return OmegaConf.to_container(OmegaConf.load(path), resolve=False)


def conf_defaults(rel: str, key: str = "") -> dict:
    """The node at dotted ``key`` of the YAML file ``rgbtrack/conf/<rel>`` as a plain dict (a copy)."""
    node: Any = _load_yaml(rel)
    for part in filter(None, key.split(".")):
        node = node[part]
    return dict(node)


def compose(name: str, overrides: list[str]):
    """The config ``python -m rgbtrack.<name>`` would see with these overrides (Hydra's compose API)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name=name, overrides=overrides)


def plain(node) -> Any:
    """An OmegaConf node (or anything else) as plain Python containers."""
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def convert(value: Any, annotation: Any, key: str) -> Any:
    """``value`` as the type ``annotation`` (int, float, bool, str, tuple[T, ...], tuple[T, T], list, dict,
    X | None); ConfigError naming ``key`` when it does not convert."""
    value = plain(value)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        errors = []
        for a in rest:
            try:
                return convert(value, a, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{key}: {value!r} fits none of {rest}")
    if annotation is Any or annotation is typing.Any:
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {value!r}")
        return tuple(convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin in (list, dict) or annotation in (list, dict):
        want = origin or annotation
        if not isinstance(value, want):
            raise ConfigError(f"{key}: expected a {want.__name__}, got {value!r}")
        return value
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if annotation in (int, float):
        if isinstance(value, bool) or value is None:
            raise ConfigError(f"{key}: expected {_NAMES[annotation]}, got {value!r}")
        try:
            out = annotation(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected {_NAMES[annotation]}, got {value!r}") from None
        if annotation is int and isinstance(value, float) and value != out:
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return out
    if annotation is str:
        if isinstance(value, (dict, list)) or value is None:
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return str(value)
    return value


def build(cls, node: Mapping | None = None, where: str = "", defaults: Mapping | None = None, **overrides):
    """An instance of dataclass ``cls`` from ``defaults``, then ``node``, then ``overrides``, each value
    converted to its field's annotated type. ConfigError for an unknown key, a missing one or a bad value
    (``__post_init__`` range checks are reported with ``where`` in front)."""
    values = {**(defaults or {}), **(plain(node) or {}), **overrides}
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known: {', '.join(sorted(fields))})")
    missing = [n for n, f in fields.items() if n not in values and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{prefix}{missing[0]}: missing value")
    kwargs = {k: convert(v, hints[k], f"{prefix}{k}") for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where or cls.__name__}: {e}") from None


class Configurable:
    """Mixin for a settings dataclass whose defaults are the YAML node ``CONF = (file, dotted key)``; key ""
    is the whole file, e.g. ``("trainer/cpu.yaml", "")`` for the option of a config group."""

    CONF: ClassVar[tuple[str, str]]

    @classmethod
    def from_config(cls, node: Mapping | None = None, **overrides):
        """The YAML defaults, updated by ``node`` and ``overrides`` (see ``build``)."""
        rel, key = cls.CONF
        return build(cls, node, where=key or _group(rel), defaults=conf_defaults(rel, key), **overrides)


def _group(rel: str) -> str:
    """Where a config group's file lands in the composed config: ``trainer/cpu.yaml`` -> ``trainer`` (so an
    error names ``trainer.precision``, the key a user sets); "" for a top-level file."""
    parent = Path(rel).parent.as_posix()
    return "" if parent == "." else parent.replace("/", ".")


def value(cfg: Mapping, key: str, annotation: Any):
    """``cfg[key]`` converted to ``annotation`` (ConfigError naming ``key``)."""
    return convert(cfg[key], annotation, key)
