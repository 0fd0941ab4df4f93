"""Training: one loop (:mod:`~cabra_models.training.loop`) and one job per network it trains.

>>> from cabra_models.training import TeacherTrainConfig, StudentTrainConfig
>>> TeacherTrainConfig().log_every, StudentTrainConfig().log_every
(100, 50)
"""
from cabra_models.training.loop import NonFiniteLoss, TrainConfig, Trainer, iteration_seed
from cabra_models.training.student import (StudentTrainConfig, load_demonstrations, load_student_checkpoint,
                                           record_student_data, train_student)
from cabra_models.training.teacher import TeacherTrainConfig, load_teacher_checkpoint, parse_task_weights, train_teacher

__all__ = ["NonFiniteLoss", "StudentTrainConfig", "TeacherTrainConfig", "TrainConfig", "Trainer", "iteration_seed",
           "load_demonstrations", "load_student_checkpoint", "load_teacher_checkpoint", "parse_task_weights",
           "record_student_data", "train_student", "train_teacher"]
