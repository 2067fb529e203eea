"""Config loading: a YAML profile (default: the embedded demo profile), `-s key.path=value`
overrides parsed as YAML, and pydantic validation whose errors name the file and line (or the
override), the key, and the nearest valid key."""
from __future__ import annotations

import difflib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError

PROFILES = Path(__file__).parent / "profiles"
DEFAULT_PROFILE = PROFILES / "demo.yaml"
# Top-level keys that configure the run, not a stage (never part of a recipe key).
RUN_KEYS = ("remote",)


def command_line(*args: str, config: str | Path | None = None, sets: typing.Iterable[str] = (),
                 store: str | Path | None = None) -> str:
    """The `pipeline ARGS -c CONFIG -s ITEM... --store STORE` line a user would type (quoted for
    a POSIX shell): what error messages and reports tell them to run."""
    words = ["pipeline", *args]
    if config is not None:
        words += ["-c", str(config)]
    for item in sets:
        words += ["-s", item]
    if store is not None:
        words += ["--store", str(store)]
    import shlex

    return shlex.join(words)


@dataclass
class LoadedConfig:
    config: Any                     # the validated root model (PipelineConfig by default)
    remote: str | None = None       # `remote:` from the YAML file or an override
    source: str = ""                # the file the config came from
    origins: dict[str, str] = field(default_factory=dict)  # dotted key -> "file:line" / "-s ..."


def _yaml():
    import yaml

    return yaml


def _line_map(node: Any, prefix: str, where: str, out: dict[str, str]) -> None:
    """dotted key -> 'file:line' for every mapping key of a composed YAML node."""
    yaml = _yaml()
    if not isinstance(node, yaml.MappingNode):
        return
    for knode, vnode in node.value:
        key = f"{prefix}{knode.value}"
        out[key] = f"{where}:{knode.start_mark.line + 1}"
        _line_map(vnode, f"{key}.", where, out)


def read_yaml(path: Path) -> tuple[dict[str, Any], dict[str, str]]:
    yaml = _yaml()
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {path}: {e.strerror}") from None
    try:
        data = yaml.safe_load(text)
        node = yaml.compose(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{line}: invalid YAML: {getattr(e, 'problem', None) or e}") from None
    if data is None:
        return {}, {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must be a mapping of sections, "
                          f"got {type(data).__name__}")
    origins: dict[str, str] = {}
    _line_map(node, "", str(path), origins)
    return data, origins


def apply_override(data: dict[str, Any], origins: dict[str, str], item: str) -> None:
    """Apply one `key.path=value` override (value parsed as YAML) in place."""
    yaml = _yaml()
    where = f"-s {item}"
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key or any(not p for p in key.split(".")):
        raise ConfigError(f"{where}: expected key.path=value (e.g. -s captions.top_k=3)")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: value is not valid YAML: {getattr(e, 'problem', e)}") from None
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            raise ConfigError(f"{where}: '{'.'.join(parts[:i + 1])}' is a value, not a section")
        node = child
    node[parts[-1]] = value
    origins[key] = where


def _submodel(annotation: Any) -> type | None:
    """The pydantic model inside an annotation (unwrapping Optional/Annotated), if any."""
    from pydantic import BaseModel

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _submodel(arg)
        if found is not None:
            return found
    return None


def _describe(model: type, loc: tuple[Any, ...]) -> tuple[str, list[str] | None]:
    """(dotted key for an error location, the valid sibling keys when the last part is not a
    field). Union branch tags pydantic adds to `loc` are dropped."""
    parts: list[str] = []
    current: type | None = model
    for i, item in enumerate(loc):
        if isinstance(item, int):
            parts[-1:] = [f"{parts[-1]}[{item}]"] if parts else [f"[{item}]"]
            continue
        if current is None:
            break
        fields = current.model_fields
        if item not in fields:
            if i == len(loc) - 1:
                return ".".join([*parts, str(item)]), sorted(fields)
            break  # a union tag such as 'str' or 'list[int]'
        parts.append(str(item))
        current = _submodel(fields[item].annotation)
    return ".".join(parts), None


def _origin(key: str, origins: dict[str, str], source: str) -> str:
    probe = key.split("[")[0]
    while probe:
        if probe in origins:
            return origins[probe]
        probe = probe.rpartition(".")[0]
    return source


def _format_errors(err: Any, model: type, origins: dict[str, str], source: str) -> str:
    lines = []
    for e in err.errors():
        key, siblings = _describe(model, tuple(e["loc"]))
        where = _origin(key, origins, source)
        if e["type"] == "extra_forbidden":
            leaf = key.rpartition(".")[2]
            parent = key.rpartition(".")[0]
            close = difflib.get_close_matches(leaf, siblings or [], n=1, cutoff=0.6)
            if close:
                hint = f"did you mean '{f'{parent}.' if parent else ''}{close[0]}'?"
            else:
                hint = "valid keys here: " + ", ".join(siblings or [])
            lines.append(f"{where}: unknown config key '{key}' ({hint})")
        elif not key:        # a check across sections: its message names the keys
            lines.append(f"{where}: {e['msg'].removeprefix('Value error, ')}")
        else:
            got = e.get("input")
            shown = "" if isinstance(got, dict) else f" (got {got!r})"
            lines.append(f"{where}: config key '{key}': {e['msg']}{shown}")
    return "\n".join(dict.fromkeys(lines))


def profile_path(path: str | Path) -> Path:
    """A config file path, or the name of an embedded profile (`demo`, `paper`, `test`)."""
    p = Path(path)
    embedded = PROFILES / f"{path}.yaml"
    if not p.exists() and p.suffix == "" and embedded.exists():
        return embedded
    return p


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                model: type | None = None, default: str | Path | None = None) -> LoadedConfig:
    """Load and validate the config: `path` (else `default`, else the demo profile), then the
    overrides in order. Raises ConfigError with every problem, each naming where it is."""
    from pydantic import ValidationError

    if model is None:
        from schemas.config import PipelineConfig

        model = PipelineConfig
    source = profile_path(path) if path else Path(default) if default else DEFAULT_PROFILE
    data, origins = read_yaml(source)
    for item in overrides:
        apply_override(data, origins, item)
    remote = data.pop("remote", None)
    if remote is not None and not isinstance(remote, str):
        raise ConfigError(f"{_origin('remote', origins, str(source))}: 'remote' must be a URL string")
    try:
        cfg = model.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format_errors(e, model, origins, str(source))) from None
    return LoadedConfig(cfg, remote, str(source), origins)
