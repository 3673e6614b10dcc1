"""The control problem as configuration: presets, problem YAML files and ``--set`` overrides.

One definition of the problem (core.config.ProblemConfig) is loaded from one YAML file and used
by every ``selftrig`` subcommand and by the nodes:

- :func:`load_problem` ``(source, overrides)``: ``source`` is a preset name (``paper``, ``tradeoff``:
  the files in :func:`core.paths.default_problems_dir`) or the path of a YAML file with the
  blocks of ProblemConfig (``gains``, ``cost``, ``noise``, ``domain``, ``tau_min``, ``tau_max``;
  a block or field left out keeps the paper's value); ``overrides`` are ``KEY=VALUE`` strings
  (``cost.sampling_cost=0.01``, ``cost.q=[1,1,1]``, ``tau_max=constant:0.5``), the value parsed
  with ``yaml.safe_load``.
- :func:`build_tau_max`: the tau_max provider the problem names (core.stability.taumax.make_tau_max).
- :func:`check_node_parameters`: the nodes' explicit parameters (k1, ..., tau_max) must agree
  with the problem; a disagreement is refused, naming the parameter and both values.

Every error is a :class:`ConfigError` naming the offending key or value.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Iterable, Mapping

from selftrig_ros.core.config import ProblemConfig, TauMaxSpec, field_default, from_mapping
from selftrig_ros.core.errors import ConfigError
from selftrig_ros.core.paths import default_problems_dir

DEFAULT_PROBLEM = "paper"
_YAML_SUFFIXES = (".yaml", ".yml")


def preset_names() -> list[str]:
    """Names of the shipped presets (the ``*.yaml`` stems in the presets directory)."""
    directory = default_problems_dir()
    return sorted(path.stem for path in directory.glob("*.yaml")) if directory.is_dir() else []


def problem_file(source: str | Path) -> Path:
    """The YAML file of a preset name or a path (a path is anything with a ``/`` or a .yaml/.yml suffix)."""
    text = str(source)
    if isinstance(source, Path) or "/" in text or text.endswith(_YAML_SUFFIXES):
        path = Path(text).expanduser()
        if not path.is_file():
            raise ConfigError(f"problem file {text!r} does not exist")
        return path
    path = default_problems_dir() / f"{text}.yaml"
    if not text or not path.is_file():
        raise ConfigError(f"unknown problem preset {text!r} (presets: {', '.join(preset_names()) or 'none found'}; "
                          "or give the path of a problem YAML file)")
    return path


def read_problem_mapping(source: str | Path) -> dict:
    """The mapping a preset or YAML file holds (``yaml.safe_load``; an empty file is ``{}``)."""
    import yaml

    path = problem_file(source)
    try:
        mapping = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"problem file {str(path)!r} is unreadable: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"problem file {str(path)!r} is not valid YAML: {' '.join(str(exc).split())}") from exc
    if mapping is None:
        return {}
    if not isinstance(mapping, dict):
        raise ConfigError(f"problem file {str(path)!r} must hold a mapping of the problem blocks, "
                          f"got {type(mapping).__name__}")
    return mapping


def parse_override(text: str) -> tuple[tuple[str, ...], Any]:
    """``"cost.q=[1,1,1]"`` -> (("cost", "q"), [1, 1, 1]): a known dotted key and its YAML value.

    Raises
    ------
    ConfigError
        No ``=``, an unknown key (named, with the keys known at that level) or a value that is not YAML.
    """
    import yaml

    if not isinstance(text, str) or "=" not in text:
        raise ConfigError(f"override {text!r} must have the form KEY=VALUE, e.g. cost.sampling_cost=5")
    key, _, raw = text.partition("=")
    key = key.strip()
    path = tuple(part.strip() for part in key.split("."))
    _check_key(path, key)
    try:
        if path == ("tau_max",) and not raw.strip().startswith("{"):
            value = raw.strip() or None  # the text form, as is: "constant: 0.5" is not a YAML mapping here
        else:
            value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        raise ConfigError(f"override {key}: value {raw!r} is not valid YAML") from None
    if value is None:
        raise ConfigError(f"override {key}: empty value in {text!r}")
    return path, value


def _check_key(path: tuple[str, ...], key: str) -> None:
    cls: Any = ProblemConfig
    for depth, part in enumerate(path):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        if part not in fields:
            where = ".".join(path[:depth])
            known = ", ".join(fields) if fields else "none (not a block)"
            raise ConfigError(f"unknown problem key {key!r} (known{' under ' + where if where else ''}: {known})")
        field = fields[part]
        default = field_default(field)
        cls = type(default) if dataclasses.is_dataclass(default) else None


def _as_mapping(problem: ProblemConfig) -> dict:
    """``problem`` as a nested mapping of plain values (lists, not tuples) that from_mapping takes back."""
    def plain(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, tuple):
            return list(value)
        return value

    return plain(problem.to_dict())


def apply_override(problem: ProblemConfig, text: str) -> ProblemConfig:
    """``problem`` with one ``KEY=VALUE`` override applied (validated like a file)."""
    path, value = parse_override(text)
    mapping = _as_mapping(problem)
    block = mapping
    for part in path[:-1]:
        if not isinstance(block.get(part), dict):  # tau_max.value on a spec: the spec is a mapping here
            block[part] = {}
        block = block[part]
    block[path[-1]] = value
    try:
        return from_mapping(ProblemConfig, mapping)
    except ConfigError as exc:
        raise ConfigError(f"override {'.'.join(path)}={_show(value)}: {exc}") from None


def _show(value: Any) -> str:
    return value if isinstance(value, str) else repr(value)


def load_problem(source: str | Path | Mapping | ProblemConfig | None = DEFAULT_PROBLEM,
                 overrides: Iterable[str] = ()) -> ProblemConfig:
    """The problem of a preset name, a YAML path or a mapping, with ``KEY=VALUE`` overrides applied in order.

    ``None`` means the default preset (``paper``). Fields a file leaves out keep ProblemConfig's
    defaults (the paper's values).

    Raises
    ------
    ConfigError
        Unknown preset, missing or invalid file, unknown key (named, with the known ones), or an
        invalid value (field and value named).
    """
    if isinstance(overrides, str):
        overrides = [overrides]
    if isinstance(source, ProblemConfig):
        problem, name = source, "given"
    else:
        if source is None:
            source = DEFAULT_PROBLEM
        mapping, name = (dict(source), "mapping") if isinstance(source, Mapping) else \
            (read_problem_mapping(source), str(source))
        try:
            problem = from_mapping(ProblemConfig, mapping)
        except ConfigError as exc:
            raise ConfigError(f"problem {name!r}: {exc}") from None
    for text in overrides:
        problem = apply_override(problem, text)
    return problem


def dump_problem(problem: ProblemConfig) -> str:
    """``problem`` as a problem YAML file (every field; ``load_problem`` of it gives ``problem`` back)."""
    import yaml

    mapping = _as_mapping(problem)
    mapping["tau_max"] = problem.tau_max.text() if problem.tau_max.value is None else \
        f"constant:{problem.tau_max.value!r}"
    return yaml.safe_dump(mapping, sort_keys=False, default_flow_style=None)


def split_overrides(text: str) -> list[str]:
    """``"cost.sampling_cost=5; tau_max=mati"`` -> the two overrides (the nodes' ``problem_set`` form)."""
    return [part.strip() for part in str(text).split(";") if part.strip()]


def build_tau_max(problem: ProblemConfig, models_dir: Path | None = None):
    """The tau_max provider ``problem.tau_max`` names (core.stability.taumax.make_tau_max)."""
    from selftrig_ros.core.stability.taumax import make_tau_max

    return make_tau_max(problem.tau_max.provider_spec(), problem, models_dir=models_dir)


def field_value(problem: ProblemConfig, path: str) -> Any:
    """The value at a dotted field path, e.g. ``field_value(p, "cost.sampling_cost")``."""
    value: Any = problem
    for part in path.split("."):
        value = getattr(value, part)
    return value


# --------------------------------------------------------------------------------------------
# The nodes' explicit parameters

NODE_PARAMETERS: dict[str, str] = {
    "k1": "gains.k1",
    "k2": "gains.k2",
    "k3": "gains.k3",
    "tau_min": "tau_min",
    "e_w_half_width": "noise.e_w_half_width",
    "nu_half_width": "noise.nu_half_width",
    "tau_max": "tau_max.name",
    "tau_max_value": "tau_max.value",
}
"""Node parameter -> the ProblemConfig field it duplicates."""


def _normalised(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return tuple(float(v) for v in value)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return value


def check_node_parameters(problem: ProblemConfig, values: Mapping[str, Any], *, source: str) -> None:
    """Refuse node parameters that disagree with the problem (no silent override).

    Parameters
    ----------
    problem : the node's problem (from its ``problem`` / ``problem_set`` parameters).
    values : the parameters given explicitly, ``{name: value}``; names outside
        :data:`NODE_PARAMETERS` are ignored.
    source : how the problem was given (named in the message).

    Raises
    ------
    ConfigError
        ``parameter k1=2.0 disagrees with the problem 'paper': gains.k1 = 1.5``.
    """
    for name, value in values.items():
        path = NODE_PARAMETERS.get(name)
        if path is None:
            continue
        expected = field_value(problem, path)
        if _normalised(value) != _normalised(expected):
            shown = problem.tau_max.text() if name in ("tau_max", "tau_max_value") else expected
            raise ConfigError(f"parameter {name}={_normalised(value)!r} disagrees with the problem {source!r}: "
                              f"{'tau_max' if name in ('tau_max', 'tau_max_value') else path} = {_show(shown)} (drop the "
                              f"parameter, or change the problem, e.g. problem_set:=\"{_hint(name, value)}\")")


def _hint(name: str, value: Any) -> str:
    if name == "tau_max":
        return "tau_max=constant:VALUE" if value == "constant" else f"tau_max={value}"
    if name == "tau_max_value":
        return f"tau_max=constant:{value}"
    value = list(value) if isinstance(value, (list, tuple)) else value
    return f"{NODE_PARAMETERS[name]}={value}"


__all__ = ["DEFAULT_PROBLEM", "NODE_PARAMETERS", "TauMaxSpec", "apply_override", "build_tau_max",
           "check_node_parameters", "dump_problem", "field_value", "load_problem", "parse_override", "preset_names",
           "problem_file", "read_problem_mapping", "split_overrides"]
