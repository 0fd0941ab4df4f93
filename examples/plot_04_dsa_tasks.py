"""
DSA between tasks
=================

Dynamical Similarity Analysis compares the dynamics of two systems through linear operators fitted
to their delay-embedded states, aligned by the best orthogonal change of coordinates
(:doc:`/methods_dsa`). Here the systems are the five compound tasks, for the teacher and for the
student, over the movement epoch: :func:`cabra_analysis.dsa.compare` returns the labelled
task x task matrix.

The paper's protocol is ``n_delays=90, rank=150`` on 25 principal components of 32 directions;
this example uses 4 directions and small sizes so that it runs in seconds. The first call in a
fresh environment compiles the alignment's inner loop (about 15 s, once; cached on disk).
"""

import matplotlib.pyplot as plt
import numpy as np

from cabra_analysis import dsa
from cabra_models.experiments.rollout import student_rollouts, teacher_rollouts
from cabra_models.persistence.zoo import load_student, load_teacher
from cabra_models.plant.tasks import FULL_TASKS

teacher, student = load_teacher(), load_student()
directions = np.linspace(0, 2 * np.pi, 4, endpoint=False)
rollouts = {
    "teacher": teacher_rollouts(teacher, FULL_TASKS, directions=directions, noise=False),
    "student": student_rollouts(student, teacher, FULL_TASKS, directions=directions),
}

# %%
# Both ran the same trials (delay 50, a 200-step movement), so the student's ``epoch``
# coordinate (stable, delay, movement, hold) labels the teacher's time axis too. Keep the movement.
rollouts["teacher"] = rollouts["teacher"].assign_coords(epoch=rollouts["student"]["epoch"])
settings = dict(n_delays=10, rank=20, n_components=8, score_method="euclidean", progress=False)
distances = {}
for name, ds in rollouts.items():
    moving = ds["hidden"].isel(time=(ds["epoch"] == "movement").values)
    distances[name] = dsa.compare(moving, dim="task", **settings)
print(distances["student"].to_pandas().round(3))

# %%
# The result is a DataArray with the parameters in its attrs:
print({key: distances["student"].attrs[key] for key in ("n_delays", "rank", "n_components", "score_method")})

# %%
fig, axes = plt.subplots(1, 2, figsize=(9, 4), layout="constrained")
vmax = max(float(d.max()) for d in distances.values())
for ax, (name, d) in zip(axes, distances.items()):
    image = ax.imshow(d, vmin=0, vmax=vmax, cmap="magma")
    ax.set(xticks=range(d.sizes["task"]), yticks=range(d.sizes["task"]), title=f"{name}: DSA distance")
    ax.set_xticklabels(d["task"].values, rotation=90)
    ax.set_yticklabels(d["task_other"].values)
    off = d.values[~np.eye(d.sizes["task"], dtype=bool)]
    ax.set_xlabel(f"mean between tasks {off.mean():.3f}")
fig.colorbar(image, ax=axes, shrink=0.8)
