"""Training: one loop (:mod:`~cabra_models.training.loop`), one job per network it trains, the
recipes the project ships (:mod:`~cabra_models.training.recipes`) and sweeps of them over seeds
(:mod:`~cabra_models.training.sweep`).

>>> from cabra_models.training import TeacherTrainConfig, StudentTrainConfig
>>> TeacherTrainConfig().log_every, StudentTrainConfig().log_every
(100, 50)
"""
from cabra_models.training.loop import (
           NonFiniteLoss,
           TrainConfig,
           Trainer,
           iteration_seed,
)
from cabra_models.training.student import StudentTrainConfig, train_student
from cabra_models.training.teacher import (
           TeacherTrainConfig,
           parse_task_weights,
           train_teacher,
)

__all__ = ["NonFiniteLoss", "StudentTrainConfig", "TeacherTrainConfig", "TrainConfig", "Trainer", "iteration_seed",
           "parse_task_weights", "train_student", "train_teacher"]
