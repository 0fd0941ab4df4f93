"""Shipping: a training checkpoint exported to a model folder of ``data/`` with its evaluation and card.

The held-out evaluation is recomputed from the exported weights, so the shipped numbers are those
of the shipped weights (a test reloads them and checks); :mod:`cabra_models.persistence.zoo`
loads what this module writes.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from cabra_models.experiments.evaluate import evaluate_student, evaluate_teacher
from cabra_models.persistence.checkpoint import (
    atomic_write_bytes,
    load_checkpoint,
    sha256,
    ship_model,
)
from cabra_models.persistence.demonstrations import load_demonstrations
from cabra_models.persistence.zoo import (
    STUDENT_DIR,
    TEACHER_DIR,
    load_student_checkpoint,
    load_teacher_checkpoint,
)
from cabra_models.release.model_card import write_model_card

__all__ = ["FLOAT16_TOLERANCE", "ship_student", "ship_teacher"]

#: float16 weights ship only if they move no task's held-out hand L1 by more than this (m)
FLOAT16_TOLERANCE = 1e-4


def ship_teacher(checkpoint: str | Path, dest: str | Path = TEACHER_DIR) -> Path:
    """Export a teacher training checkpoint (e.g. ``runs/teacher/best.pt``) to ``dest``.

    The held-out evaluation is recomputed here, so the shipped numbers are those of the shipped
    weights (a test reloads them and checks).
    """
    payload = load_checkpoint(checkpoint, kind="teacher")
    teacher = load_teacher_checkpoint(checkpoint)
    evaluation = evaluate_teacher(teacher)
    folder = ship_model(dest, kind="teacher", config=teacher.config, model=teacher, history=payload["history"],
                        info={"iteration": payload["iteration"], "train_config": payload["train_config"],
                              "evaluation": evaluation})
    write_model_card(folder)
    return folder


def ship_student(checkpoint: str | Path, dest: str | Path = STUDENT_DIR, *, snapshots: bool = True,
                 half: bool = False) -> Path:
    """Export a student training checkpoint (e.g. ``runs/student/best.pt``) to ``dest``.

    The held-out evaluation (per-task hand L1, natural code pairs) is recomputed on the run's stored
    held-out demonstrations, so the shipped numbers are those of the shipped weights. With
    ``snapshots`` the run's weight snapshots are copied to ``dest/snapshots`` in float16 (half the
    size; the Figure 4 quantities were computed from the float32 weights during training and are in
    the history) and listed (with checksums) in ``snapshots.json``.

    With ``half`` the weights ship in float16 if that moves no task's held-out hand L1 by more than
    :data:`FLOAT16_TOLERANCE` (else in float32); both evaluations and the largest shift go into
    ``config.json`` (``float16``), and the shipped ``evaluation`` is that of the shipped weights.
    """
    checkpoint = Path(checkpoint)
    payload = load_checkpoint(checkpoint, kind="student")
    student = load_student_checkpoint(checkpoint)
    heldout = load_demonstrations(checkpoint.parent / "demonstrations.pt")["heldout"]

    def evaluation(model) -> dict:
        ev = evaluate_student(model, heldout)
        ev["tasks"] = {k: {**v, "code_pair": list(v["code_pair"])} for k, v in ev["tasks"].items()}
        return ev

    ev = evaluation(student)
    info = {"iteration": payload["iteration"], "train_config": payload["train_config"]}
    dtype = None
    if half:
        rounded = load_student_checkpoint(checkpoint)
        with torch.no_grad():
            for p in rounded.state_dict().values():
                if p.is_floating_point():
                    p.copy_(p.to(torch.float16).to(p.dtype))
        ev16 = evaluation(rounded)
        shift = max(abs(ev16["tasks"][t]["hand_l1"] - ev["tasks"][t]["hand_l1"]) for t in ev["tasks"])
        use16 = shift <= FLOAT16_TOLERANCE
        info["float16"] = {"shipped": use16, "largest_shift_m": shift, "tolerance_m": FLOAT16_TOLERANCE,
                           "evaluation_float32": ev}
        if use16:
            ev, dtype = ev16, torch.float16
    folder = ship_model(dest, kind="student", config=student.config, model=student, history=payload["history"],
                        info={**info, "evaluation": ev}, dtype=dtype)
    snap_dir = checkpoint.parent / "snapshots"
    if snapshots and snap_dir.is_dir():
        out = Path(dest) / "snapshots"
        out.mkdir(exist_ok=True)
        listing = {}
        for f in sorted(snap_dir.glob("iter_*.safetensors")):
            tensors = load_file(str(f))
            save_file({k: v.to(torch.float16) if v.is_floating_point() else v for k, v in tensors.items()},
                      str(out / f.name), metadata={"dtype": "float16, from the float32 training snapshot"})
            listing[f.name] = sha256(out / f.name)
        atomic_write_bytes(Path(dest) / "snapshots.json", json.dumps(listing, indent=2).encode())
    write_model_card(folder)
    return folder

