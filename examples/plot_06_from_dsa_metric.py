"""
Moving from dsa-metric
======================

:class:`cabra_analysis.dsa.DSA` takes dsa-metric's ``DSA`` arguments, with its defaults, and its
``fit_score()`` returns what dsa-metric's returns; changing the import is enough. The numbers
differ where dsa-metric's optimiser stops short: it searches the rotations with Adam through a
Cayley map, which cannot reach a reflection, while cabra's solver searches the whole orthogonal
group. The :doc:`methods page </methods_dsa>` explains both and has the full migration table
("Coming from dsa-metric"). This example needs the ``dsa-metric`` extra.
"""

import inspect

import DSA as dsa_metric  # dsa-metric's package
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from cabra_analysis import dsa
from cabra_analysis.dsa import DSA

rng = np.random.default_rng(0)


def damped_rotation(theta, trials=5, steps=80, noise=0.05):
    """(trials, steps, 3) states of a noisy linear system turning by ``theta`` per step in a plane."""
    a = 0.98 * np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0], [0, 0, 0.9]])
    x = np.empty((trials, steps, 3))
    x[:, 0] = rng.standard_normal((trials, 3))
    for t in range(1, steps):
        x[:, t] = x[:, t - 1] @ a.T + noise * rng.standard_normal((trials, 3))
    return x


slow = damped_rotation(0.1)
reflection = np.diag([1.0, -1.0, 1.0])  # an orthogonal change of coordinates with determinant -1
systems = {"slow": slow, "slow, reflected": slow @ reflection, "fast": damped_rotation(0.3)}

# %%
# The same call with both classes. dsa-metric runs 1,500 Adam steps by default; 500 keep this
# example short (cabra's class accepts ``iters`` and ignores it: its solver runs to convergence).
arguments = dict(n_delays=4, rank=8, score_method="euclidean", iters=500)
theirs = dsa_metric.DSA(list(systems.values()), **arguments).fit_score()
ours = DSA(list(systems.values()), **arguments).fit_score()
names = list(systems)
print("dsa-metric", pd.DataFrame(theirs, names, names).round(4), sep="\n")
print("cabra", pd.DataFrame(ours, names, names).round(4), sep="\n")

# %%
# A reflected copy has the same dynamics: cabra's distance is zero to rounding, dsa-metric's is
# not. For labelled output, the parameters in ``attrs`` and the solver's options, call
# :func:`cabra_analysis.dsa.compare`, which ``DSA`` runs (``DSA.distances_`` holds its result).
print(dsa.compare(systems, n_delays=4, rank=8, progress=False).to_pandas().round(4))

fig, axes = plt.subplots(1, 2, figsize=(8, 3.6), layout="constrained")
for ax, matrix, title in ((axes[0], theirs, "dsa-metric DSA"), (axes[1], ours, "cabra_analysis.dsa.DSA")):
    image = ax.imshow(matrix, vmin=0, vmax=max(theirs.max(), ours.max()), cmap="magma")
    ax.set(xticks=range(3), yticks=range(3), title=title)
    ax.set_xticklabels(names, rotation=30)
    ax.set_yticklabels(names)
    for (i, j), value in np.ndenumerate(matrix):
        ax.text(j, i, f"{value:.3f}", ha="center", va="center", color="w" if value < 0.1 else "k")
fig.colorbar(image, ax=axes, shrink=0.8)

# %%
# The arguments and their defaults, read from the three signatures: dsa-metric's ``DSA`` and the
# ``DMD`` it fits (whose arguments ``DSA`` passes on), cabra's ``DSA`` and :func:`~cabra_analysis.dsa.compare`.
# "—" is an argument the function does not have. cabra's ``DSA`` takes dsa-metric's DMD
# arguments as keywords (``**dmd_kwargs``); which of them it uses, ignores or refuses is in the
# methods page's table.


def defaults(function):
    return {name: p.default for name, p in inspect.signature(function).parameters.items()
            if p.kind is not p.VAR_KEYWORD}


theirs_dsa, theirs_dmd = defaults(dsa_metric.DSA), defaults(dsa_metric.DMD)
ours_dsa, ours_compare = defaults(DSA), defaults(dsa.compare)


def shown(table, name):
    if name not in table:
        return "—"
    value = table[name]
    if value is inspect.Parameter.empty:
        return "(required)"
    return getattr(value, "__name__", repr(value))


rows = [n for n in theirs_dsa] + [n for n in theirs_dmd if n not in theirs_dsa and n != "data"]
table = pd.DataFrame({"dsa-metric": [shown(theirs_dsa, n) if n in theirs_dsa else shown(theirs_dmd, n) for n in rows],
                      "cabra DSA": [shown(ours_dsa, n) if n in theirs_dsa else "**dmd_kwargs" for n in rows],
                      "cabra compare": [shown(ours_compare, n) for n in rows]}, index=rows)
print(table.to_string())
