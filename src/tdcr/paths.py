"""Where the project's folders are: config/, models/, bags/ (source checkout, or an installed share/)."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = "tdcr"
_REPO = Path(__file__).resolve().parents[2]


def _share() -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE))
    except Exception:  # not installed through colcon / ament: fall back to the checkout
        return None


def project_dir() -> Path:
    """The checkout (or installed share/ folder) holding config/ and models/."""
    if (_REPO / "config" / "robot.yaml").is_file():
        return _REPO
    share = _share()
    return share if share is not None else _REPO


def config_dir() -> Path:
    """config/ folder; TDCR_CONFIG_DIR overrides it."""
    env = os.environ.get("TDCR_CONFIG_DIR")
    return Path(env) if env else project_dir() / "config"


def models_dir() -> Path:
    env = os.environ.get("TDCR_MODELS_DIR")
    return Path(env) if env else project_dir() / "models"


def bags_dir() -> Path:
    """bags/ in the current working directory's checkout, or TDCR_BAGS_DIR."""
    env = os.environ.get("TDCR_BAGS_DIR")
    return Path(env) if env else project_dir() / "bags"
