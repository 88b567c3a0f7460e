"""Data specs: the YAML files in data_specs/ that hold every dataset and protocol number.

`load_spec(kind)` reads `data_specs/<kind>.yaml` (or a path to a YAML file),
resolves `extends:`, fills in the schema's `default:` entries, and checks the
result against `data_specs/schema.yaml`: an unknown or misspelt key, a wrong
type or a missing required key is an `UnderclothError` naming the key and the
file. The result is complete: code reads every key it uses with `spec[key]`.
"""

from __future__ import annotations

import copy
import math
from functools import lru_cache
from pathlib import Path

import yaml

from toolkit.errors import UnderclothError, closest

SPEC_DIR = Path(__file__).resolve().parent.parent / "data_specs"
MAX_EXTENDS = 8


def spec_dir() -> Path:
    """The folder of the shipped data specs (source tree or installed package)."""
    if (SPEC_DIR / "schema.yaml").is_file():
        return SPEC_DIR
    from importlib.resources import files

    return Path(str(files("data_specs")))


def available_specs() -> list[str]:
    """Names of the shipped specs (file stems, the schema excluded)."""
    return sorted(p.stem for p in spec_dir().glob("*.yaml") if p.stem != "schema")


def _read_yaml(path: Path) -> dict:
    try:
        with open(path) as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise UnderclothError(f"{path}: cannot read the spec ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise UnderclothError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UnderclothError(f"{path}: a spec must be a mapping of keys to values, not {type(data).__name__}")
    return data


@lru_cache(maxsize=1)
def _schema() -> dict:
    return _read_yaml(spec_dir() / "schema.yaml")


def _type_ok(value, kind: str) -> bool:
    if kind == "str":
        return isinstance(value, str)
    if kind == "bool":
        return isinstance(value, bool)
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "list":
        return isinstance(value, list)
    if kind in ("dict", "map"):
        return isinstance(value, dict)
    raise ValueError(f"schema: unknown type {kind!r}")


def _check(value, rule: dict, where: str, path: Path, required: bool) -> None:
    """Check `value` at key path `where` against a schema rule; raise naming the key and the file."""
    def fail(problem: str):
        raise UnderclothError(f"{path}: key '{where}': {problem}")

    if value is None:
        if rule.get("nullable"):
            return
        fail(f"is empty; expected a {rule['type']}")
    if not _type_ok(value, rule["type"]):
        fail(f"expected a {rule['type']}, got {type(value).__name__} {value!r}")
    if rule["type"] == "number" and not math.isfinite(value):
        fail(f"{value!r} is not a finite number")
    if "enum" in rule and value not in rule["enum"]:
        fail(f"{value!r} is not one of {', '.join(map(str, rule['enum']))}")
    if "min" in rule and value < rule["min"]:
        fail(f"{value!r} is below the minimum {rule['min']}")
    if rule["type"] == "list" and "items" in rule:
        for i, item in enumerate(value):
            _check(item, rule["items"], f"{where}[{i}]", path, required)
    elif rule["type"] == "map":
        key_type = rule.get("key_type", "str")
        for key, item in value.items():
            if not _type_ok(key, key_type):
                fail(f"key {key!r} must be a {key_type}" + ("; quote ids such as \"00005\"" if key_type == "str" else ""))
            if "values" in rule:
                _check(item, rule["values"], f"{where}.{key}", path, required)
    elif rule["type"] == "dict":
        keys = rule.get("keys", {})
        for key, item in value.items():
            if key not in keys:
                close = closest(str(key), keys)
                hint = f"; did you mean '{close}'?" if close else f"; known keys: {', '.join(keys)}"
                raise UnderclothError(f"{path}: unknown key '{where + '.' if where else ''}{key}'{hint}")
            _check(item, keys[key], f"{where + '.' if where else ''}{key}", path, required)
        if required:
            for key, sub in keys.items():
                if sub.get("required") and key not in value:
                    raise UnderclothError(f"{path}: missing required key '{where + '.' if where else ''}{key}'")


def _merge(base, over, rule: dict):
    """`over` on top of `base`: dicts with fixed keys merge key by key, everything else is replaced."""
    if rule.get("type") == "dict" and isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for key, value in over.items():
            sub = rule.get("keys", {}).get(key, {})
            out[key] = _merge(base[key], value, sub) if key in base else value
        return out
    return over


def _fill_defaults(value: dict, rule: dict) -> dict:
    """`value` with every absent key of a dict rule set from its `default:` (or from the sibling key named by
    `default_from:`), in nested dicts too (a copy)."""
    out = dict(value)
    for key, sub in rule.get("keys", {}).items():
        if key not in out:
            if "default" in sub:
                out[key] = copy.deepcopy(sub["default"])
            elif "default_from" in sub and sub["default_from"] in out:
                out[key] = copy.deepcopy(out[sub["default_from"]])
        if sub.get("type") == "dict" and isinstance(out.get(key), dict):
            out[key] = _fill_defaults(out[key], sub)
    return out


def _resolve_path(kind: str | Path) -> Path:
    p = Path(kind)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise UnderclothError(f"{p}: no such spec file")
        return p
    path = spec_dir() / f"{kind}.yaml"
    if str(kind) == "schema" or not path.is_file():
        raise UnderclothError(f"{path}: no data spec '{kind}'; known kinds: {', '.join(available_specs())} "
                              "(set \"kind\" in dataset.json to one of them)")
    return path


def load_spec(kind: str | Path) -> dict:
    """The validated spec for `kind` (a name in data_specs/ or a .yaml path), `extends:` resolved and the
    schema's defaults filled in.

    The result carries `kind` (the name asked for) and `path` (the file read).
    """
    path = _resolve_path(kind)
    schema = _schema()
    chain = []
    current = path
    while True:
        data = _read_yaml(current)
        _check(data, schema, "", current, required=False)
        chain.append((current, data))
        parent = data.get("extends")
        if parent is None:
            break
        if len(chain) > MAX_EXTENDS or parent in [p.stem for p, _ in chain]:
            raise UnderclothError(f"{current}: key 'extends': '{parent}' makes a loop of specs")
        beside = current.parent / f"{parent}.yaml"
        current = beside if beside.is_file() else _resolve_path(parent)
    merged: dict = {}
    for _, data in reversed(chain):
        merged = _merge(merged, {k: v for k, v in data.items() if k != "extends"}, schema)
    merged = _fill_defaults(merged, schema)
    _check(merged, schema, "", path, required=True)
    merged = copy.deepcopy(merged)
    merged["kind"] = Path(kind).stem
    merged["path"] = str(path)
    return merged
