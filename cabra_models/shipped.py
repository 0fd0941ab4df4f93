"""The models shipped in ``data/``: export from a training checkpoint, load with checksums verified.

``data/teacher/`` holds ``weights.safetensors``, ``config.json`` (the model config, the training
schedule, the iteration and the held-out evaluation it shipped with), ``history.json`` (held-out
hand L1 per task over iterations, training loss) and ``manifest.json`` (SHA-256 of each file).
"""
from __future__ import annotations

from pathlib import Path

from cabra_models.checkpoint import CheckpointError, load_checkpoint, load_shipped, ship_model
from cabra_models.teacher import Teacher, TeacherConfig

__all__ = ["DATA_DIR", "TEACHER_DIR", "load_teacher", "ship_teacher"]

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
TEACHER_DIR = DATA_DIR / "teacher"


def ship_teacher(checkpoint: str | Path, dest: str | Path = TEACHER_DIR) -> Path:
    """Export a teacher training checkpoint (e.g. ``runs/teacher/best.pt``) to ``dest``.

    The held-out evaluation is recomputed here, so the shipped numbers are those of the shipped
    weights (a test reloads them and checks).
    """
    from cabra_models.train import evaluate_teacher, load_teacher_checkpoint

    payload = load_checkpoint(checkpoint, kind="teacher")
    teacher = load_teacher_checkpoint(checkpoint)
    evaluation = evaluate_teacher(teacher)
    return ship_model(dest, kind="teacher", config=teacher.config, model=teacher, history=payload["history"],
                      info={"iteration": payload["iteration"], "train_config": payload["train_config"],
                            "evaluation": evaluation})


def load_teacher(folder: str | Path = TEACHER_DIR) -> Teacher:
    """The shipped teacher, rebuilt from its stored config; checksums are verified first.

    Example
    -------
    >>> teacher = load_teacher()            # doctest: +SKIP
    >>> teacher.config.n_hidden             # doctest: +SKIP
    256
    """
    info, weights, digest = load_shipped(folder, kind="teacher")
    teacher = Teacher(TeacherConfig(**info["config"]))
    try:
        teacher.load_state_dict(weights)
    except RuntimeError as err:
        raise CheckpointError(f"{folder}: weights do not fit the stored config ({err})") from err
    teacher.checkpoint_sha256 = digest
    teacher.shipped_info = info
    return teacher
