"""cabra models: the arm, the task suite, the teacher and the CABRA student, and their training.

Submodules are imported on use (``from cabra_models.plant.arm import Arm``); this top level stays light.
"""
__version__ = "0.1.0"

__all__ = ["__version__"]
