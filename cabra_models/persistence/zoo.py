"""The model zoo: the models shipped in ``data/`` and those in training checkpoints, loaded with
their checksums verified. Load-only: :mod:`cabra_models.release.ship` writes the shipped folders.

This module is the one place that knows where ``data/`` is (:data:`DATA_DIR`): the folder the
environment variable ``CABRA_DATA`` names (a copy of the models elsewhere) if it is set; else the
repository's ``data/`` folder in a source checkout; else, in an installed package, the copy the wheel
carries as ``cabra_models/shipped/``.

A shipped model folder holds ``weights.safetensors``, ``config.json`` (the model config, the
training schedule, the iteration and the held-out evaluation it shipped with), ``history.json``
(held-out hand L1 per task over iterations, training loss), ``manifest.json`` (SHA-256 of each
file) and its model card ``README.md``.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import torch
from safetensors.torch import load_file

from cabra_models.networks.student import Student, StudentConfig
from cabra_models.networks.teacher import Teacher, TeacherConfig
from cabra_models.persistence.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_shipped,
    load_weights,
    sha256,
)
from cabra_models.runtime import rng_preserved

__all__ = ["ABLATIONS_DIR", "DATA_DIR", "STUDENT_DIR", "TEACHER_DIR", "ablation_names", "load_ablation",
           "load_snapshot_file", "load_student", "load_student_checkpoint", "load_student_seed",
           "load_student_snapshot", "load_teacher", "load_teacher_checkpoint", "shipped_info", "student_seeds",
           "student_snapshots"]



def _data_dir() -> Path:
    if os.environ.get("CABRA_DATA"):
        return Path(os.environ["CABRA_DATA"]).resolve()
    package = Path(__file__).resolve().parents[1]  # cabra_models/
    checkout = package.parent / "data"
    if (checkout / "teacher").is_dir():  # a source checkout (or an editable install of one)
        return checkout
    return package / "shipped"  # an installed wheel


#: the shipped models' folder: ``$CABRA_DATA`` if set, else the checkout's ``data/``, else the
#: installed package's ``cabra_models/shipped/``
DATA_DIR = _data_dir()
TEACHER_DIR = DATA_DIR / "teacher"
STUDENT_DIR = DATA_DIR / "student"
ABLATIONS_DIR = DATA_DIR / "ablations"  # one student per folder, loaded by name (load_ablation)
SEEDS = "seeds"  # a shipped student's recipe at other training seeds: <student>/seeds/seed<N>/ (student_seeds)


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
    folder = Path(folder)
    snaps = student_snapshots(folder)
    if iteration not in snaps:
        raise KeyError(f"no snapshot at iteration {iteration} in {folder}; available: {sorted(snaps)}")
    path = snaps[iteration]
    listing = json.loads((folder / "snapshots.json").read_text())
    if listing.get(path.name) != sha256(path):
        raise CheckpointError(f"{path}: checksum does not match snapshots.json (corrupted or replaced)")
    info, _, _ = load_shipped(folder, kind="student")
    return _student_from_snapshot(info["config"], path)


def _student_from_snapshot(config: dict, path: Path):
    """A student of ``config`` with the (float16 or float32) weights of snapshot file ``path``, in eval mode."""
    weights = {k: v.to(torch.float32) if v.is_floating_point() else v for k, v in load_file(str(path)).items()}
    with rng_preserved():
        student = Student(StudentConfig(**config))
    student = load_weights(student, weights, path)
    student.eval()
    return student


def load_snapshot_file(path: str | Path):
    """The student at one weight snapshot file, ``<folder>/snapshots/iter_XXXXXX.safetensors``, of a
    shipped student (checked against its ``snapshots.json``) or of a training run (its config from the
    run's ``config.json``; the file is the run's own, unverified).

    Example
    -------
    >>> snap = ABLATIONS_DIR / "no-diayn" / "snapshots" / "iter_001000.safetensors"
    >>> load_snapshot_file(snap).config.diayn
    0.0
    """
    path = Path(path)
    folder = path.parent.parent
    if path.parent.name != "snapshots" or not path.name.startswith("iter_") or path.suffix != ".safetensors":
        raise ValueError(f"{path}: expected a weight snapshot <folder>/snapshots/iter_XXXXXX.safetensors")
    if not path.is_file():
        raise FileNotFoundError(f"no snapshot at {path}")
    iteration = int(path.stem.split("_")[1])
    if (folder / "snapshots.json").is_file():
        return load_student_snapshot(iteration, folder)
    run_config = folder / "config.json"
    if not run_config.is_file():
        raise FileNotFoundError(f"{path}: its run folder {folder} has no config.json to build the student from")
    stored = json.loads(run_config.read_text())
    if stored.get("kind") != "student":
        raise CheckpointError(f"{run_config} is a {stored.get('kind')!r} run, not a student's")
    return _student_from_snapshot(stored["model"], path)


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


def load_teacher_checkpoint(path: str | Path) -> Teacher:
    """Rebuild a teacher from a training checkpoint (``checkpoint.pt`` or ``best.pt``)."""
    payload = load_checkpoint(path, kind="teacher")
    with rng_preserved():  # the initialisation is overwritten: it must not move the caller's generator
        teacher = Teacher(TeacherConfig(**payload["config"]))
    return load_weights(teacher, payload["model"], path)


def load_student_checkpoint(path: str | Path) -> Student:
    """Rebuild a student from a training checkpoint (``checkpoint.pt`` or ``best.pt``), in eval mode.

    Example
    -------
    >>> student = load_student_checkpoint("runs/student/best.pt")     # doctest: +SKIP
    """
    payload = load_checkpoint(path, kind="student")
    with rng_preserved():  # the initialisation is overwritten: it must not move the caller's generator
        student = Student(StudentConfig(**payload["config"]))
    student = load_weights(student, payload["model"], path)
    student.eval()
    return student

