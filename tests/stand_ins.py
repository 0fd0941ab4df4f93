"""Stand-in data for the figures' tests: synthetic inputs in the figures' schemas, seeded, no models.

Figure 5
    :func:`fig5_tiny_config` (a few trials, a short protocol), :func:`fig5_rollouts` (teacher
    and student rollouts in :mod:`cabra_analysis.rollouts`' schema, with the ``epoch`` coordinate
    and the student's ``core``) and :func:`fig5_data` (what ``compute`` makes of them, seconds).
Training seeds
    :func:`seeds_values`: three made-up seeds of every headline number, shaped as
    :func:`figures.seeds_spread.seed_values` returns them.
Student training
    :func:`student_demonstrations` (demonstrations from an arm driven by random smooth
    excitations, in :class:`~cabra_models.persistence.demonstrations.Demonstrations`) and
    :func:`student_data` (a run's train and held-out sets).

Examples
--------
>>> config = fig5_tiny_config()
>>> teacher, student = fig5_rollouts(config)
>>> int((teacher["epoch"] == "movement").sum()) == config.movement_steps, "core" in student
(True, True)
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from cabra_analysis import dims
from cabra_analysis.rollouts import synthetic_rollouts
from figures.fig5_dsa_subspaces import Fig5Config, Fig5Data, compute
from figures.rollout_cache import NETWORKS
from figures.seeds_spread import HEADLINES

__all__ = ["fig5_data", "fig5_rollouts", "fig5_tiny_config", "seeds_values", "student_data", "student_demonstrations"]

STABLE_SAMPLES = 26  # the reset sample and the 25 stable steps
HOLD_SAMPLES = 5


def fig5_tiny_config() -> Fig5Config:
    """Figure 5's config on a few stand-in trials: 4 directions x 2 repeats, m = 3 / 4 of 16 units."""
    return Fig5Config(n_directions=4, repeats=2, m_teacher=3, m_student=4, n_delays=3, rank=8,
                      n_boot=2, chance_samples=200, n_units=16, movement_steps=20, delay_steps=5)


def fig5_rollouts(config: Fig5Config, seed: int = 0) -> tuple[xr.Dataset, xr.Dataset]:
    """Synthetic teacher and student rollouts in the schema, with an epoch coordinate (stable,
    delay, movement, hold) and the student's ``core``."""
    n_time = STABLE_SAMPLES + config.delay_steps + config.movement_steps + HOLD_SAMPLES
    epoch = np.array(["stable"] * STABLE_SAMPLES + ["delay"] * config.delay_steps
                     + ["movement"] * config.movement_steps + ["hold"] * HOLD_SAMPLES)
    out = []
    for k, network in enumerate(NETWORKS):
        ds = synthetic_rollouts(n_tasks=len(config.tasks), n_conditions=config.n_directions,
                                n_repeats=config.repeats, n_time=n_time, n_units=config.n_units,
                                seed=seed + 10 * k)
        ds = ds.assign_coords({dims.TASK: list(config.tasks), "epoch": (dims.TIME, epoch)})
        ds.attrs.update(model=network, checkpoint_hash=f"standin-{network}-{seed}",
                        delay_steps=config.delay_steps)
        if network == "student":
            ds["core"] = ds["hidden"] - ds["perturbation"]
            ds.attrs["teacher_checkpoint_hash"] = f"standin-teacher-{seed}"
        out.append(ds)
    return out[0], out[1]


def fig5_data(seed: int = 0) -> Fig5Data:
    """Figure 5's data from :func:`fig5_rollouts` on :func:`fig5_tiny_config` (seconds)."""
    config = fig5_tiny_config()
    return compute(*fig5_rollouts(config, seed), config)


def seeds_values() -> xr.Dataset:
    """Three made-up seeds of every headline number (and its teacher counterpart), seed 0 shipped."""
    ids = [h.id for h in HEADLINES] + [h.teacher_id for h in HEADLINES if h.teacher_id]
    rng = np.random.default_rng(0)
    value = 1 + 0.1 * rng.standard_normal((len(ids), 3))
    return xr.Dataset({"value": (("number", "seed"), value)}, coords={"number": ids, "seed": [0, 1, 2]},
                      attrs={"shipped_seed": 0})


def student_demonstrations(tasks=(0, 1), delays=((5, 40), (10, 45)), n=6, seed=0) -> dict:
    """Synthetic demonstrations: hand and feedback from an arm driven by random smooth excitations."""
    import torch

    from cabra_models.persistence.demonstrations import Demonstrations
    from cabra_models.plant.arm import Arm
    from cabra_models.plant.tasks import FULL_TASKS

    arm, g = Arm(), torch.Generator().manual_seed(seed)
    out = {}
    for k in tasks:
        for D, L in delays:
            u = torch.sigmoid(torch.randn(n, L, 6, generator=g).cumsum(1) * 0.2 - 1.5)  # (n, L, 6)
            s0 = arm.reset(batch_size=n)
            states = arm.rollout(s0, u)  # (n, L, 42)
            fb = torch.cat([arm.observe(s0)[:, None], arm.observe(states[:, :-1])], 1)  # (n, L, 14)
            task = torch.zeros(n, L, 4)
            task[:, 5:, 0] = 0.3 + 0.1 * k
            task[:, 5 + D:, 1] = 1.0
            task[:, 5:, 2:] = torch.randn(n, 1, 2, generator=g) * 0.1
            obs = torch.cat([task, fb], -1)
            hand = torch.cat([arm.hand(s0)[:, None], arm.hand(states)], 1)
            out[FULL_TASKS[k], D] = Demonstrations(
                task=FULL_TASKS[k], task_index=k, delay_steps=D, go_step=5 + D, midpoint=L // 2 + 3, obs=obs,
                cues=task.clone(), excitation=u, hand=hand, direction=torch.zeros(n))
    return out


def student_data(demos: dict) -> dict:
    """A student run's data: ``demos`` to train on and a small held-out set."""
    return {"train": demos, "heldout": student_demonstrations(n=4, seed=1)}
