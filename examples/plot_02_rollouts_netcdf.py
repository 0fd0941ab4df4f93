"""
Rollouts as labelled data, saved to netCDF
==========================================

Rollouts are xarray Datasets in one schema (:mod:`cabra_analysis.rollouts`): named dims
(task, condition, repeat, time, unit, ...), CF-style ``long_name`` and ``units`` on every
variable and coordinate, and the provenance in ``attrs``. :func:`~cabra_analysis.rollouts.save_rollouts`
checks the schema and writes compressed netCDF; :func:`~cabra_analysis.rollouts.load_rollouts`
reads it back and checks it again.
"""

import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from cabra_analysis.rollouts import load_rollouts, save_rollouts
from cabra_models.experiments.rollout import teacher_rollouts
from cabra_models.persistence.zoo import load_teacher

teacher = load_teacher()
ds = teacher_rollouts(teacher, ["FullReach", "FullCircleClk"], directions=[0.0, 1.571, 3.142, 4.712], noise=False)
print(dict(ds.sizes))

# %%
# Save and load: the round trip gives the same Dataset, attrs included.
tmp = tempfile.TemporaryDirectory()
folder = Path(tmp.name)
save_rollouts(ds, folder / "teacher.nc")
back = load_rollouts(folder / "teacher.nc")
print(f"{(folder / 'teacher.nc').stat().st_size / 1e6:.1f} MB on disk; identical: {back.identical(ds)}")

# %%
# What each variable is, from its attrs:
table = pd.DataFrame({name: {"long_name": var.attrs["long_name"], "units": var.attrs["units"],
                             "dims": ", ".join(var.dims)} for name, var in back.data_vars.items()}).T
print(table.to_string())

# %%
# and where it came from:
for key in ("model", "checkpoint_hash", "seed", "cabra_version", "dt"):
    print(f"{key}: {back.attrs[key]}")

# %%
# xarray's plots read ``long_name`` and ``units`` for their axis labels.
circle = back.sel(task="FullCircleClk", repeat=0)
busiest = int(circle["hidden"].var(["condition", "time"]).argmax("unit"))  # the unit that varies most
fig, (ax_hand, ax_unit) = plt.subplots(1, 2, figsize=(9, 3.5), layout="constrained")
circle["hand"].sel(xy="x").plot.line(x="time", hue="direction", ax=ax_hand)
circle["hidden"].sel(unit=busiest).plot.line(x="time", hue="direction", ax=ax_unit, add_legend=False)
ax_hand.set_title("FullCircleClk, four directions")
ax_unit.set_title(f"unit {busiest}")
tmp.cleanup()
