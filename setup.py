"""Package layout for setuptools; everything else is in pyproject.toml.

The robot models, courses and formulations stay at the repository's top level (``models/``,
``formulations/``) and travel in the wheel as package data under ``lwhr_qp/_data/``;
``lwhr_qp/resources.py`` finds them in either place.  The code packages are discovered, so a
new subpackage of ``lwhr_qp`` needs no entry here.  tests/test_packaging.py checks the wheel
and the sdist against the repository, file by file.
"""

from setuptools import find_packages, setup

DATA = {  # package in the wheel -> folder in the repository
    "lwhr_qp._data.models.lwhr": "models/lwhr",
    "lwhr_qp._data.models.courses": "models/courses",
    "lwhr_qp._data.models.robots": "models/robots",
    "lwhr_qp._data.formulations": "formulations",
}

setup(
    packages=find_packages(include=["lwhr_qp", "lwhr_qp.*"]) + list(DATA),
    package_dir=dict(DATA),
    package_data={"lwhr_qp": ["py.typed"], **{pkg: ["*"] for pkg in DATA}},
)
