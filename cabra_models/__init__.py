"""cabra models: the arm, the task suite, the teacher and the CABRA student, and their training.

Subpackages by role, imported on use (``from cabra_models.plant.arm import Arm``); this top level
stays light. ``__version__`` is the installed distribution's (one source: ``pyproject.toml``).
"""
from importlib.metadata import PackageNotFoundError, version
from importlib.util import find_spec

if find_spec("torch") is None:  # the analysis library installs without torch; the models need it
    raise ImportError('cabra_models needs PyTorch, which is not installed: pip install "cabra[models]" '
                      "(cabra_analysis runs without it)")

try:
    __version__ = version("cabra")
except PackageNotFoundError:  # a source tree on sys.path without an install
    __version__ = "0+unknown"

__all__ = ["__version__"]
