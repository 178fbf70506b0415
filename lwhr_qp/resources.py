"""Where the shipped data lives: the robot models, the courses and the QP formulations.

The repository keeps them at its top level (``models/``, ``formulations/``).  A wheel
carries them as package data under ``lwhr_qp/_data/`` (``pyproject.toml`` maps the two
top-level folders there), so an installed package never looks outside itself.  A source
checkout (an editable install, or running from the repository) has no ``_data/`` and
reads the top-level folders directly.

Every module that opens a shipped file asks here (``model.py``, ``model_files.py``,
``terrain.py``, ``formulation.py``); nothing else builds a path to the data.
"""

from __future__ import annotations

import importlib.resources
from functools import cache
from pathlib import Path

from .errors import LwhrError

DATA_FOLDERS = ("models", "formulations")


class DataNotFoundError(LwhrError):
    """The package's data folders are missing (a broken or zipped install)."""


@cache
def package_root() -> Path:
    """The installed ``lwhr_qp`` package folder, as a real file-system path."""
    root = importlib.resources.files("lwhr_qp")
    if not isinstance(root, Path):  # e.g. imported from a zip: MuJoCo and Pinocchio need real files
        raise DataNotFoundError(f"lwhr_qp is not installed as files ({root!r}); install it with pip, unzipped")
    return root


@cache
def data_dir(folder: str) -> Path:
    """The folder ``models`` or ``formulations``: packaged (wheel) first, else the checkout's top level."""
    if folder not in DATA_FOLDERS:
        raise ValueError(f"unknown data folder {folder!r}; one of {DATA_FOLDERS}")
    root = package_root()
    candidates = (root / "_data" / folder, root.parent / folder)
    for path in candidates:
        if path.is_dir():
            return path
    raise DataNotFoundError(
        f"lwhr_qp data folder {folder!r} not found (looked in {', '.join(str(p) for p in candidates)}); "
        "reinstall the package"
    )


def models_dir() -> Path:
    """``models/``: the robot (``lwhr/``) and the shipped courses (``courses/``)."""
    return data_dir("models")


def formulations_dir() -> Path:
    """``formulations/``: the shipped QP formulations."""
    return data_dir("formulations")
