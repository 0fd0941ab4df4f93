"""The networks a command runs on: the shipped ones by default, else a training checkpoint or a
shipped model's folder given by path."""
from __future__ import annotations

from pathlib import Path

from cabra_models.networks.student import Student
from cabra_models.networks.teacher import Teacher
from cabra_models.persistence.zoo import (
    load_student,
    load_student_checkpoint,
    load_teacher,
    load_teacher_checkpoint,
)

__all__ = ["student_from", "teacher_from"]


def teacher_from(path: Path | None) -> Teacher:
    """The shipped teacher, a shipped teacher's folder or a teacher training checkpoint."""
    if path is None:
        return load_teacher()
    return load_teacher(path) if Path(path).is_dir() else load_teacher_checkpoint(path)


def student_from(path: Path | None) -> Student:
    """The shipped student, a shipped student's folder (``data/student/seeds/seed1``) or a training checkpoint."""
    if path is None:
        return load_student()
    return load_student(path) if Path(path).is_dir() else load_student_checkpoint(path)
