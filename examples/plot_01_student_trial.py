"""
The shipped models: one student trial
=====================================

Load the shipped teacher and student and roll the student out on the five compound tasks, one
reach direction each. The teacher records each task's demonstration, the student's encoder reads
it (one extension and one retraction code per trial) and the decoder drives the arm in closed loop
under those codes. The student's hand should follow the teacher's.
"""

import matplotlib.pyplot as plt

from cabra_models.experiments.rollout import student_rollouts
from cabra_models.persistence.zoo import load_student, load_teacher

teacher = load_teacher()  # data/teacher, checksums verified
student = load_student()  # data/student: the headline configuration
print(student.config.n_codes, "adapters; hidden units:", student.config.n_hidden)

# %%
# One direction (0 rad) per task, delay 50 steps, no noise: five trials in a few seconds. The
# result is a labelled Dataset over (task, condition, repeat, time, ...).
ds = student_rollouts(student, teacher, directions=[0.0])
print(ds["segment_codes"].squeeze(["condition", "repeat"]).to_pandas())

# %%
# The hand paths, the student's (solid) over the teacher's (dashed), and the code that drives
# the decoder at each step of one task.
trial = ds.isel(condition=0, repeat=0)
fig, (ax_path, ax_codes) = plt.subplots(1, 2, figsize=(9, 4), layout="constrained")
for task in trial["task"].values:
    one = trial.sel(task=task)
    line, = ax_path.plot(one["hand"].sel(xy="x"), one["hand"].sel(xy="y"), label=task)
    ax_path.plot(one["teacher_hand"].sel(xy="x"), one["teacher_hand"].sel(xy="y"), "--",
                 color=line.get_color(), lw=1)
ax_path.set(xlabel="hand x (m)", ylabel="hand y (m)", aspect="equal", title="student (solid), teacher (dashed)")
ax_path.legend(fontsize="small")

codes = trial["codes"].sel(task="Figure8")  # (time, code): each code's weight at each step
ax_codes.imshow(codes.T, aspect="auto", origin="lower", cmap="Greys", interpolation="nearest",
                extent=(float(codes.time[0]), float(codes.time[-1]), -0.5, codes.sizes["code"] - 0.5))
ax_codes.axvline(trial.attrs["go_step"] * trial.attrs["dt"], color="tab:red", lw=1, label="go cue")
ax_codes.set(xlabel="time (s)", ylabel="code", title="Figure8: active code")
ax_codes.legend(fontsize="small")

# %%
# Hand L1 to the teacher (m), per task, averaged over the trial:
l1 = abs(trial["hand"] - trial["teacher_hand"]).sum("xy").mean("time")
print(l1.to_pandas().round(4))
