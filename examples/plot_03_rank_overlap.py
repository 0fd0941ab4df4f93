"""
Effective rank and subspace overlap against chance
==================================================

Two of the paper's measures on the shipped teacher's hidden states, task by task:

- the effective rank, the number of principal components that hold 95% of the variance, with a
  bootstrap over trials (:func:`~cabra_analysis.rank.effective_rank`; the resamples sit on a
  ``bootstrap`` dim, so the error bar is a ``.std("bootstrap")``);
- the overlap of the tasks' principal subspaces (:func:`~cabra_analysis.subspace.subspace_overlap`),
  set against the overlap of random subspaces of the same size
  (:func:`~cabra_analysis.subspace.random_overlap_baseline`, analytic mean ``m / units``).

The paper uses 32 directions; eight keep this example fast.
"""

import matplotlib.pyplot as plt
import numpy as np

from cabra_analysis.rank import effective_rank
from cabra_analysis.subspace import random_overlap_baseline, subspace_overlap
from cabra_models.experiments.rollout import teacher_rollouts
from cabra_models.persistence.zoo import load_teacher
from cabra_models.plant.tasks import TASK_NAMES

directions = np.linspace(0, 2 * np.pi, 8, endpoint=False)
ds = teacher_rollouts(load_teacher(), TASK_NAMES, directions=directions, repeats=2, seed=0)
hidden = ds["hidden"]  # (task, condition, repeat, time, unit); shorter tasks NaN-padded at the end
print(dict(hidden.sizes))

# %%
# Effective rank per task: all 16 trials pooled (``rank``), and ten resamples of the trials.
er = effective_rank(hidden, n_boot=10, seed=0)
print(er[["rank", "mean", "std"]].to_pandas().round(2))

# %%
# Overlap of the tasks' 12-dimensional principal subspaces (the paper's m for the teacher), and
# 10,000 random pairs of 12-dimensional subspaces of the 256 units.
m = 12
overlap = subspace_overlap(hidden, m=m)
chance = random_overlap_baseline(hidden.sizes["unit"], m, n_samples=10_000, seed=0)
between = overlap.values[~np.eye(len(TASK_NAMES), dtype=bool)]
print(f"between tasks: mean {between.mean():.3f}; random subspaces: {float(chance['mean']):.3f} "
      f"(analytic m / units = {float(chance['analytic']):.4f})")

fig, (ax_rank, ax_overlap, ax_chance) = plt.subplots(1, 3, figsize=(12, 3.8), layout="constrained")
ax_rank.bar(er["task"].values, er["mean"], yerr=er["std"], color="0.6")
ax_rank.tick_params(axis="x", rotation=90)
ax_rank.set(ylabel="effective rank (95% variance)", title="bootstrap mean ± sd")

image = ax_overlap.imshow(overlap, vmin=0, vmax=1, cmap="viridis")
ax_overlap.set(xticks=range(len(TASK_NAMES)), yticks=range(len(TASK_NAMES)), title=f"overlap, m = {m}")
ax_overlap.set_xticklabels(TASK_NAMES, rotation=90, fontsize="small")
ax_overlap.set_yticklabels(TASK_NAMES, fontsize="small")
fig.colorbar(image, ax=ax_overlap, shrink=0.8)

ax_chance.hist(chance["overlap"], bins=40, color="0.7", label="random subspaces")
ax_chance.hist(between, bins=20, color="tab:blue", alpha=0.7, label="between tasks")
ax_chance.set(xlabel="overlap", ylabel="count", yscale="log", title="against chance")
ax_chance.legend(fontsize="small")
