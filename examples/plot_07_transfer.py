"""
Transfer to a new target path
=============================

Compositional transfer (:mod:`cabra_models.experiments.transfer`): both networks are frozen, and
a policy over each one's task interface (the teacher's ten rule inputs, the student's ten adapter
codes), a (steps, 10) matrix of logits, is optimised with Adam so that the hand draws a path
neither network was trained on. The paper's claim is that the student, whose interface is a bank
of reusable movement pieces, gets much closer than the teacher.

The optimisations of the shipped results take minutes (350 steps x 5 seeds per network and
target); this example plots those results, read without torch by
:func:`~cabra_models.experiments.transfer.results.load_transfer`, and reruns the first steps of
one of them.
"""

import matplotlib.pyplot as plt
import numpy as np

from cabra_models.experiments.transfer import TransferConfig, load_transfer, optimise_policy, summarise
from cabra_models.persistence.zoo import load_teacher

results = load_transfer()  # data/transfer/transfer.nc, checksum verified
print(dict(results.sizes))

# %%
# Final hand L1 to the target (m), mean and sd over the five initialisation seeds, for the soft
# policy (each step's interface weights a softmax):
summary = summarise(results)
for target in results["target"].values:
    final = summary[(target, "soft")]["final"]
    print(f"{target:9s}  teacher {final['teacher'][0]:.4f} +- {final['teacher'][1]:.4f}   "
          f"student {final['student'][0]:.4f} +- {final['student'][1]:.4f}   ratio {final['ratio']:.1f}")

# %%
# The two-petal target, the final hand path of each seed, the loss over the optimisation and the
# student's policy (the weight of each adapter code at each step of the trial, seed 0).
soft = results.sel(target="two_petal", variant="soft")
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), layout="constrained")
path = soft["target_path"]
axes[0].plot(path.sel(xy="x"), path.sel(xy="y"), color="k", lw=3, alpha=0.3, label="target")
for network, color in (("teacher", "tab:orange"), ("student", "tab:blue")):
    hand = soft["hand"].sel(network=network)
    for seed in hand["seed"].values:
        axes[0].plot(hand.sel(seed=seed, xy="x"), hand.sel(seed=seed, xy="y"), color=color, lw=0.8,
                     label=network if seed == 0 else None)
    loss = soft["loss"].sel(network=network).dropna("step")
    axes[1].semilogy(loss["step"], loss.mean("seed"), color=color, label=network)
axes[0].set(xlabel="hand x (m)", ylabel="hand y (m)", aspect="equal", title="two-petal: final paths")
axes[0].legend(fontsize="small")
axes[1].set(xlabel="optimisation step", ylabel="hand L1 (m), mean over seeds", title="loss")
axes[1].legend(fontsize="small")
weights = soft["weights"].sel(network="student", seed=0)  # (trial_step, interface)
axes[2].imshow(weights.T, aspect="auto", origin="lower", cmap="Greys", interpolation="nearest")
axes[2].axvline(results.attrs["go_step"], color="tab:red", lw=1)
axes[2].set(xlabel="trial step", ylabel="adapter code", title="student policy (seed 0); go cue in red")

# %%
# The same optimisation, run here for its first 20 steps: the shipped teacher, seed 0. Each
# seed's row is exactly the run it would be alone, so the loss curve is the shipped one's start
# (up to the float32 rounding of another CPU).
run = optimise_policy(load_teacher(), "two_petal", seeds=[0], config=TransferConfig(steps=20), progress=False)
shipped = soft["loss"].sel(network="teacher", seed=0).values[:21]
print("loss, rerun:  ", np.round(run.loss[0, ::5], 5))
print("loss, shipped:", np.round(shipped[::5], 5))
print(f"largest difference {np.abs(run.loss[0] - shipped).max():.1e} m")
