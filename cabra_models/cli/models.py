"""The networks a command runs on: the shipped ones by default, else a training checkpoint or a
shipped model's folder given by path."""
from __future__ import annotations

from pathlib import Path

from cabra_models.networks.student import Student
from cabra_models.networks.teacher import Teacher
from cabra_models.persistence.zoo import (
    load_snapshot_file,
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
    """The shipped student, a shipped student's folder (``data/student/seeds/seed1``), a training
    checkpoint, or a weight snapshot of either (``<folder>/snapshots/iter_XXXXXX.safetensors``)."""
    if path is None:
        return load_student()
    if Path(path).is_dir():
        return load_student(path)
    if Path(path).suffix == ".safetensors":
        return load_snapshot_file(path)
    return load_student_checkpoint(path)
