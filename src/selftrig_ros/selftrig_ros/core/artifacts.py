"""Checkpoints of value approximators and their JSON model cards.

A checkpoint is two files side by side:

``<name>.pt``
    ``torch.save`` of ``{"format": FORMAT, "config": approximator.config(), "state_dict": ...}``
    -- only tensors, str, float, int, bool, list and dict, so it loads with
    ``torch.load(path, weights_only=True)`` (no arbitrary code runs on load).
``<name>.json``
    The model card: whatever the trainer records (by convention ``problem`` =
    ``ProblemConfig.to_dict()``, ``tau_max`` = the provider's ``describe()`` incl. its table
    checksum, ``seed``, ``steps_to_convergence``, ``final_bellman_residual``,
    ``desired_properties``, ``training_wall_time_s``) plus ``format`` and ``approximator``
    (the checkpoint's config, written here).

:func:`load_checkpoint` refuses missing, truncated, foreign or malicious files and files whose
card or config disagree with what the caller expects, always with :class:`ModelFileError`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import torch

from selftrig_ros.core.dp.approximators import ValueApproximator, make_approximator
from selftrig_ros.core.config import Domain, from_mapping
from selftrig_ros.core.errors import InvalidInputError, ModelFileError, SelftrigError

FORMAT = "selftrig_ros.value_approximator/1"
_PAYLOAD_KEYS = {"format", "config", "state_dict"}


def card_path(path: Path) -> Path:
    """The model card beside checkpoint ``path`` (same name, ``.json``)."""
    return Path(path).with_suffix(".json")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _canonical(value: Any, name: str) -> Any:
    """``value`` as it reads back from strict JSON (tuples -> lists, numpy -> Python)."""
    try:
        return json.loads(json.dumps(value, default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} is not JSON-serialisable (strict, no NaN/inf): {exc}") from exc


def _write_atomically(path: Path, write) -> None:
    """Write via a temporary file in the same directory, then rename (no half-written files)."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(temporary)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def save_checkpoint(path: Path, approximator: ValueApproximator, card: Mapping, *, overwrite: bool = False) -> None:
    """Write ``path`` (.pt) and its model card ``path.with_suffix(".json")``.

    Parameters
    ----------
    path : Path
        Checkpoint file; must end in ``.pt``.
    approximator : ValueApproximator
        Its ``config()`` and ``state_dict()`` are saved.
    card : mapping
        JSON-serialisable model card (see the module docstring); ``format`` and
        ``approximator`` are added (an ``approximator`` entry must equal the config).
    overwrite : bool
        Replace existing files; otherwise refuse.

    Raises
    ------
    FileExistsError
        When either file exists and ``overwrite`` is False (nothing is written).
    InvalidInputError
        Wrong suffix, or the card is not strict-JSON-serialisable or contradicts the config.
    """
    path = Path(path)
    if path.suffix != ".pt":
        raise InvalidInputError(f"checkpoint path must end in .pt, got {path}")
    json_path = card_path(path)
    if not overwrite:
        for existing in (path, json_path):
            if existing.exists():
                raise FileExistsError(f"{existing} exists; pass overwrite=True to replace it")
    config = _canonical(approximator.config(), "approximator config")
    full_card = _canonical(dict(card), "model card")
    if "approximator" in full_card and full_card["approximator"] != config:
        raise InvalidInputError(f"card['approximator'] {full_card['approximator']} differs from the "
                                f"approximator's config {config}")
    full_card.update(format=FORMAT, approximator=config)
    state = {key: tensor.detach().cpu().clone() for key, tensor in approximator.state_dict().items()}
    payload = {"format": FORMAT, "config": config, "state_dict": state}
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_atomically(path, lambda target: torch.save(payload, target))
    text = json.dumps(full_card, indent=2, sort_keys=True, allow_nan=False) + "\n"
    _write_atomically(json_path, lambda target: target.write_text(text, encoding="utf-8"))


def _read_payload(path: Path) -> dict:
    if not path.is_file():
        raise ModelFileError(f"model file not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt or unsafe files
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ModelFileError(f"{path} is not a loadable selftrig_ros checkpoint (truncated, corrupt, "
                             f"or contains objects beyond plain data, which weights_only=True refuses): "
                             f"{type(exc).__name__}: {first_line}") from exc
    if not isinstance(payload, dict) or set(payload) != _PAYLOAD_KEYS or payload.get("format") != FORMAT:
        found = sorted(payload) if isinstance(payload, dict) else type(payload).__name__
        raise ModelFileError(f"{path} is not a {FORMAT} checkpoint (expected keys {sorted(_PAYLOAD_KEYS)} "
                             f"with format={FORMAT!r}, found {found})")
    if not isinstance(payload["config"], dict) or not isinstance(payload["state_dict"], dict):
        raise ModelFileError(f"{path}: config and state_dict must both be dicts")
    return payload


def _read_card(path: Path) -> dict:
    json_path = card_path(path)
    if not json_path.is_file():
        raise ModelFileError(f"model card not found beside {path}: {json_path}")
    try:
        card = json.loads(json_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"model card {json_path} is not valid JSON: {exc}") from exc
    if not isinstance(card, dict):
        raise ModelFileError(f"model card {json_path} must hold a JSON object, got {type(card).__name__}")
    return card


_MISSING = "<missing>"


def _first_mismatch(expected: Any, actual: Any, where: str,
                    ignore: frozenset[str] = frozenset()) -> tuple[str, Any, Any] | None:
    """First (dotted key, expected, actual) where ``expected`` is not contained in ``actual``.

    Keys in ``ignore`` (dotted paths such as ``problem.cost.sampling_cost``) are skipped, whether
    the card lacks them or holds another value.
    """
    if where in ignore:
        return None
    if isinstance(expected, dict):
        if not isinstance(actual, dict):
            return where, expected, actual
        for key, value in expected.items():
            path = f"{where}.{key}".lstrip(".")
            if path in ignore:
                continue
            if key not in actual:
                return path, value, _MISSING
            found = _first_mismatch(value, actual[key], path, ignore)
            if found:
                return found
        return None
    return None if expected == actual else (where, expected, actual)


def _shown(value: Any) -> str:
    return value if value is _MISSING else repr(value)


def load_checkpoint(path: Path, *, expected: Mapping | None = None,
                    ignore: Iterable[str] = ()) -> tuple[ValueApproximator, dict]:
    """Load a checkpoint written by :func:`save_checkpoint` and its model card.

    Parameters
    ----------
    path : Path
        The ``.pt`` file; the card is read from ``path.with_suffix(".json")``.
    expected : mapping, optional
        Entries the card must contain, e.g. ``{"problem": ProblemConfig.to_dict(), "tau_max":
        provider.describe(), "approximator": {"kind": "mlp", "hidden": 100}}``. Nested mappings
        are compared key by key (only the keys given); ``approximator`` is compared with the
        checkpoint's config. Tuples and numpy scalars compare as their JSON forms.
    ignore : dotted card paths not compared, e.g. ``{"problem.cost.sampling_cost"}`` for a
        network conditioned on the sampling cost (its card holds a range instead).

    Returns
    -------
    (ValueApproximator, dict)
        The approximator with the saved parameters, and the model card.

    Raises
    ------
    ModelFileError
        Missing, truncated or foreign file; an unpickling that would need code beyond plain
        data (refused by ``weights_only=True``); missing or invalid card; card and checkpoint
        disagreeing; parameter keys or shapes not matching the config; or the first key where
        ``expected`` differs, named with both values (``problem.cost.sampling_cost: card 15.0,
        expected 0.01``).
    """
    path = Path(path)
    payload = _read_payload(path)
    card = _read_card(path)
    config = payload["config"]
    if card.get("approximator") != config:
        raise ModelFileError(f"model card {card_path(path)} describes approximator {card.get('approximator')}, "
                             f"but {path} holds {config}")
    if expected is not None:
        wanted = _canonical(dict(expected), "expected")
        mismatch = _first_mismatch(wanted, card, "", frozenset(ignore))
        if mismatch:
            key, want, have = mismatch
            raise ModelFileError(f"{path} was made for another configuration: {key}: card {_shown(have)}, "
                                 f"expected {_shown(want)}")
    try:
        domain = from_mapping(Domain, config.get("domain"))
        # rng only seeds the initial weights, which the saved state replaces.
        approximator = make_approximator(config, domain=domain, rng=np.random.default_rng(0))
    except (SelftrigError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path} holds an invalid approximator config: {exc}") from exc
    try:
        approximator.load_state_dict(payload["state_dict"])
    except ModelFileError as exc:
        raise ModelFileError(f"{path}: {exc}") from exc
    return approximator, card
