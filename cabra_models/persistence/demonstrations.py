"""Teacher demonstrations, the student's training data: the container, its checks and its file.

:class:`Demonstrations` holds one compound task at one delay; a run folder's
``demonstrations.pt`` holds ``{"train": {...}, "heldout": {...}}`` of them, keyed by (task, delay),
written by :func:`save_demonstrations` and read back by :func:`load_demonstrations`
(:func:`cabra_models.experiments.rollout.record_demonstrations` records them from a teacher).
"""
from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import torch

from cabra_models.networks.teacher import OBSERVATION_SIZE
from cabra_models.persistence.checkpoint import CheckpointError, atomic_write_bytes, payload_digest, verify_digest
from cabra_models.plant.arm import MUSCLE_NAMES
from cabra_models.plant.tasks import COMPOUND_STEPS, CUE_SLICE, STABLE_STEPS

__all__ = ["Demonstrations", "check_demonstrations", "load_demonstrations", "save_demonstrations"]


@dataclass
class Demonstrations:
    """Teacher demonstrations of one compound task at one delay (all rows share the time axis).

    Shapes (N trials, L = 50 + D + 200 steps)::

        obs         (N, L, 18)  what the teacher read at each step, without the rule:
                                speed, go cue, visual target (2), fingertip (2), lengths (6), velocities (6)
        cues       (N, L, 4)   the task part of obs (speed, go cue, visual target): the decoder's
                                task inputs in closed loop
        excitation  (N, L, 6)   the teacher's muscle commands
        hand        (N, L+1, 2) the teacher's hand, reset sample first
        direction   (N,)        reach direction (rad)
    """

    task: str
    task_index: int  # index into FULL_TASKS
    delay_steps: int
    go_step: int  # first movement step
    midpoint: int  # step at the turn of the movement (the student's boundary prior is centred here)
    obs: torch.Tensor
    cues: torch.Tensor
    excitation: torch.Tensor
    hand: torch.Tensor
    direction: torch.Tensor

    @property
    def n_steps(self) -> int:
        return self.obs.shape[1]


def check_demonstrations(d: Demonstrations, name: str = "demonstrations") -> Demonstrations:
    """Check that one :class:`Demonstrations` has the shapes of a compound trial; return it.

    The trials hold ``L = 50 + delay + 200`` steps: ``obs`` (N, L, 18), ``cues`` (N, L, 4),
    ``excitation`` (N, L, 6), ``hand`` (N, L + 1, 2), ``direction`` (N,), and the go step and
    midpoint of that delay.

    Example
    -------
    >>> from cabra_models.experiments.rollout import record_demonstrations
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> d = record_demonstrations(Teacher(TeacherConfig(n_hidden=8)), tasks=["FullReach"], delays=[25])["FullReach", 25]
    >>> check_demonstrations(d) is d
    True
    >>> d.hand = d.hand[:, :-1]
    >>> check_demonstrations(d)
    Traceback (most recent call last):
    ...
    ValueError: demonstrations FullReach (delay 25): hand has shape (16, 275, 2), expected (16, 276, 2)
    """
    if not isinstance(d, Demonstrations):
        raise TypeError(f"{name}: expected Demonstrations, got {type(d).__name__}")
    if d.obs.ndim != 3:
        raise ValueError(f"{name} {d.task} (delay {d.delay_steps}): obs has shape {tuple(d.obs.shape)}, "
                         f"expected (trials, steps, {OBSERVATION_SIZE})")
    N = d.obs.shape[0]
    want_L = 2 * STABLE_STEPS + d.delay_steps + COMPOUND_STEPS
    want = {"obs": (N, want_L, OBSERVATION_SIZE), "cues": (N, want_L, CUE_SLICE.stop - CUE_SLICE.start),
            "excitation": (N, want_L, len(MUSCLE_NAMES)), "hand": (N, want_L + 1, 2), "direction": (N,)}
    for field_name, shape in want.items():
        got = tuple(getattr(d, field_name).shape)
        if got != shape:
            raise ValueError(f"{name} {d.task} (delay {d.delay_steps}): {field_name} has shape {got}, "
                             f"expected {shape}")
    if d.go_step != STABLE_STEPS + d.delay_steps or d.midpoint != d.go_step + COMPOUND_STEPS // 2:
        raise ValueError(f"{name} {d.task} (delay {d.delay_steps}): go step {d.go_step} and midpoint "
                         f"{d.midpoint} do not belong to a {COMPOUND_STEPS}-step movement after delay "
                         f"{d.delay_steps}")
    return d


def save_demonstrations(path: str | Path, data: Mapping[str, Mapping]) -> None:
    """Write ``{"train": demos, "heldout": demos}`` atomically (read back by :func:`load_demonstrations`)."""
    payload = {split: [dataclasses.asdict(d) for d in demos.values()] for split, demos in data.items()}
    payload = {"format": 1, "kind": "student-demonstrations", **payload}
    payload["checksum"] = payload_digest(payload)
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_demonstrations(path: str | Path) -> dict[str, dict]:
    """Read ``demonstrations.pt`` of a student run: ``{"train": {...}, "heldout": {...}}``; a file that
    does not match the checksum it was saved with is refused."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"demonstrations {path} cannot be read ({err})") from err
    if not isinstance(payload, dict) or payload.get("kind") != "student-demonstrations":
        raise CheckpointError(f"{path} does not hold student demonstrations")
    verify_digest(payload, path, remedy="record them again from the teacher (they are deterministic: "
                                        "experiments.rollout.record_student_data, then save_demonstrations)")

    def read(d: dict) -> Demonstrations:
        if "task_inputs" in d:  # written before the field was named for what it holds
            d = {**{k: v for k, v in d.items() if k != "task_inputs"}, "cues": d["task_inputs"]}
        return Demonstrations(**d)

    return {split: {(d["task"], d["delay_steps"]): read(d) for d in payload[split]}
            for split in ("train", "heldout")}
