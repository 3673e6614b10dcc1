"""Where shipped artifacts (value networks, tau_max tables, model cards, problem presets) are found."""

from __future__ import annotations

import os
from pathlib import Path

MODELS_ENV = "SELFTRIG_MODELS_DIR"
VALUE_NET_FILE = "value_net.pt"
"""File name of the shipped full-state value network in the models directory (card: value_net.json)."""
PROBLEMS_SUBDIR = ("config", "problems")
TRAINING_SUBDIR = ("config", "training")
"""Problem presets (<name>.yaml) below the package: src/selftrig_ros/config/problems in the
checkout, share/selftrig_ros/config/problems in an install."""
FAST_DDS_SUBDIR = ("config", "fastdds")


def default_models_dir() -> Path:
    """The models directory: $SELFTRIG_MODELS_DIR, else the source checkout's models/, else the
    colcon install's share/selftrig_ros/models (found from this file's install location)."""
    override = os.environ.get(MODELS_ENV)
    if override:
        return Path(override)
    here = Path(__file__).resolve()
    checkout = here.parents[4] / "models"  # src/selftrig_ros/selftrig_ros/core/paths.py
    if checkout.is_dir():
        return checkout
    for parent in here.parents:
        share = parent / "share" / "selftrig_ros" / "models"
        if share.is_dir():
            return share
    return checkout


def default_value_net_path() -> Path:
    """<models dir>/value_net.pt (see :func:`default_models_dir`)."""
    return default_models_dir() / VALUE_NET_FILE


def default_problems_dir() -> Path:
    """The problem presets: the source checkout's src/selftrig_ros/config/problems, else the
    install's share/selftrig_ros/config/problems (found from this file's install location)."""
    return _config_dir(PROBLEMS_SUBDIR)


def default_training_dir() -> Path:
    """The training presets (``selftrig train --training NAME``), found like the problem presets."""
    return _config_dir(TRAINING_SUBDIR)


def fast_dds_profiles_dir() -> Path:
    """The nodes' Fast DDS profiles (nodes.dds_profile), found like the problem presets."""
    return _config_dir(FAST_DDS_SUBDIR)


def _config_dir(subdir: tuple[str, ...]) -> Path:
    here = Path(__file__).resolve()
    checkout = here.parents[2].joinpath(*subdir)  # src/selftrig_ros/selftrig_ros/core/paths.py
    if checkout.is_dir():
        return checkout
    for parent in here.parents:
        share = parent.joinpath("share", "selftrig_ros", *subdir)
        if share.is_dir():
            return share
    return checkout
