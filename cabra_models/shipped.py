"""The models shipped in ``data/``: export from a training checkpoint, load with checksums verified.

This module is the one place that knows where ``data/`` is (:data:`DATA_DIR`).

``data/teacher/`` holds ``weights.safetensors``, ``config.json`` (the model config, the training
schedule, the iteration and the held-out evaluation it shipped with), ``history.json`` (held-out
hand L1 per task over iterations, training loss) and ``manifest.json`` (SHA-256 of each file).
"""
from __future__ import annotations

import json
from pathlib import Path

from cabra_models.checkpoint import load_checkpoint, load_shipped, load_weights, ship_model
from cabra_models.model_card import write_model_card
from cabra_models.runtime import rng_preserved
from cabra_models.teacher import Teacher, TeacherConfig

__all__ = ["ABLATIONS_DIR", "DATA_DIR", "STUDENT_DIR", "TEACHER_DIR", "ablation_names", "load_ablation",
           "load_student", "load_student_seed", "load_student_snapshot", "load_teacher", "student_seeds",
           "ship_student", "ship_teacher", "shipped_info", "student_snapshots"]

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
TEACHER_DIR = DATA_DIR / "teacher"
STUDENT_DIR = DATA_DIR / "student"
ABLATIONS_DIR = DATA_DIR / "ablations"  # one student per folder, loaded by name (load_ablation)
SEEDS = "seeds"  # a shipped student's recipe at other training seeds: <student>/seeds/seed<N>/ (student_seeds)
#: float16 weights ship only if they move no task's held-out hand L1 by more than this (m)
FLOAT16_TOLERANCE = 1e-4


def ship_teacher(checkpoint: str | Path, dest: str | Path = TEACHER_DIR) -> Path:
    """Export a teacher training checkpoint (e.g. ``runs/teacher/best.pt``) to ``dest``.

    The held-out evaluation is recomputed here, so the shipped numbers are those of the shipped
    weights (a test reloads them and checks).
    """
    from cabra_models.evaluate import evaluate_teacher
    from cabra_models.training.teacher import load_teacher_checkpoint

    payload = load_checkpoint(checkpoint, kind="teacher")
    teacher = load_teacher_checkpoint(checkpoint)
    evaluation = evaluate_teacher(teacher)
    folder = ship_model(dest, kind="teacher", config=teacher.config, model=teacher, history=payload["history"],
                        info={"iteration": payload["iteration"], "train_config": payload["train_config"],
                              "evaluation": evaluation})
    write_model_card(folder)
    return folder


def shipped_info(folder: str | Path) -> dict:
    """A shipped model's ``config.json``: its config, schedule, iteration and shipped evaluation.

    Example
    -------
    >>> shipped_info(STUDENT_DIR)["evaluation"]["mean"] < 0.01
    True
    """
    return json.loads((Path(folder) / "config.json").read_text())


def load_teacher(folder: str | Path = TEACHER_DIR) -> Teacher:
    """The shipped teacher, rebuilt from its stored config; checksums are verified first.

    Example
    -------
    >>> teacher = load_teacher()
    >>> teacher.config.n_hidden
    256
    """
    info, weights, _ = load_shipped(folder, kind="teacher")
    with rng_preserved():  # the initialisation is overwritten: it must not move the caller's generator
        teacher = Teacher(TeacherConfig(**info["config"]))
    return load_weights(teacher, weights, folder)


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
    import torch
    from safetensors.torch import load_file, save_file

    from cabra_models.checkpoint import atomic_write_bytes, sha256
    from cabra_models.evaluate import evaluate_student
    from cabra_models.training.student import load_demonstrations, load_student_checkpoint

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


def load_student(folder: str | Path = STUDENT_DIR):
    """The shipped student, rebuilt from its stored config; checksums are verified first.

    Example
    -------
    >>> student = load_student()
    >>> student.config.n_codes, student.training
    (10, False)
    >>> student.config.diayn, round(shipped_info(STUDENT_DIR)["evaluation"]["mean"], 4)
    (1.0, 0.0056)
    """
    from cabra_models.student import Student, StudentConfig

    info, weights, _ = load_shipped(folder, kind="student")
    with rng_preserved():  # the initialisation is overwritten: it must not move the caller's generator
        student = Student(StudentConfig(**info["config"]))
    student = load_weights(student, weights, folder)
    student.eval()
    return student


def student_snapshots(folder: str | Path = STUDENT_DIR) -> dict[int, Path]:
    """The shipped student's weight snapshots over training: iteration -> file."""
    return {int(f.stem.split("_")[1]): f for f in sorted((Path(folder) / "snapshots").glob("iter_*.safetensors"))}


def load_student_snapshot(iteration: int, folder: str | Path = STUDENT_DIR):
    """The shipped student at a training snapshot (float16 weights cast back to float32), its
    checksum verified against ``snapshots.json``.

    Example
    -------
    >>> sorted(student_snapshots(ABLATIONS_DIR / "no-diayn"))
    [1000]
    >>> early = load_student_snapshot(1000, ABLATIONS_DIR / "no-diayn")
    """
    import torch
    from safetensors.torch import load_file

    from cabra_models.checkpoint import CheckpointError, sha256
    from cabra_models.student import Student, StudentConfig

    folder = Path(folder)
    snaps = student_snapshots(folder)
    if iteration not in snaps:
        raise KeyError(f"no snapshot at iteration {iteration} in {folder}; available: {sorted(snaps)}")
    path = snaps[iteration]
    listing = json.loads((folder / "snapshots.json").read_text())
    if listing.get(path.name) != sha256(path):
        raise CheckpointError(f"{path}: checksum does not match snapshots.json (corrupted or replaced)")
    info, _, _ = load_shipped(folder, kind="student")
    weights = {k: v.to(torch.float32) if v.is_floating_point() else v for k, v in load_file(str(path)).items()}
    with rng_preserved():
        student = Student(StudentConfig(**info["config"]))
    student = load_weights(student, weights, path)
    student.eval()
    return student


def ablation_names(folder: str | Path = ABLATIONS_DIR) -> list[str]:
    """The ablation students shipped under ``data/ablations/``, by folder name."""
    return sorted(p.name for p in Path(folder).iterdir() if (p / "manifest.json").is_file()) \
        if Path(folder).is_dir() else []


def load_ablation(name: str, folder: str | Path = ABLATIONS_DIR):
    """A shipped ablation student by name (``data/ablations/<name>``), checksums verified.

    Example
    -------
    >>> load_ablation("no-such-ablation")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    KeyError: "no ablation 'no-such-ablation' in .../data/ablations; shipped: [...]"
    """
    names = ablation_names(folder)
    if name not in names:
        raise KeyError(f"no ablation {name!r} in {folder}; shipped: {names}")
    return load_student(Path(folder) / name)


def student_seeds(folder: str | Path = STUDENT_DIR) -> dict[int, Path]:
    """Every shipped student of one recipe, by training seed -> its folder: the student in
    ``folder`` (default: the shipped ``data/student``) under its own seed, the others from
    ``folder/seeds/seed<N>/``.

    A folder's name must agree with the seed its ``config.json`` was trained with.

    Example
    -------
    >>> seeds = student_seeds()
    >>> seeds[0] == STUDENT_DIR
    True
    >>> sorted(student_seeds(ABLATIONS_DIR / "no-diayn"))
    [0, 1, 2]
    """
    folder = Path(folder)
    found = {int(shipped_info(folder)["train_config"]["seed"]): folder}
    for sub in sorted((folder / SEEDS).glob("seed*")) if (folder / SEEDS).is_dir() else []:
        if not (sub / "manifest.json").is_file():
            continue
        seed = int(shipped_info(sub)["train_config"]["seed"])
        if sub.name != f"seed{seed}":
            raise ValueError(f"{sub}: the folder says {sub.name} but its config.json was trained with seed {seed}")
        if seed in found:
            raise ValueError(f"seed {seed} is shipped twice: {found[seed]} and {sub}")
        found[seed] = sub
    return dict(sorted(found.items()))


def load_student_seed(seed: int, folder: str | Path = STUDENT_DIR):
    """The student of ``folder``'s recipe (default: the shipped student's) trained with ``seed``
    (checksums verified); seed 0 is the student in ``folder`` itself.

    Example
    -------
    >>> load_student_seed(99)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    KeyError: 'no student of training seed 99 is shipped; shipped seeds: [0...]'
    """
    seeds = student_seeds(folder)
    if seed not in seeds:
        raise KeyError(f"no student of training seed {seed} is shipped; shipped seeds: {sorted(seeds)}")
    return load_student(seeds[seed])
