"""
Analysing your own RNN
======================

The metrics of :mod:`cabra_analysis` take plain arrays: a dict of (trials, time, units) arrays,
one per condition, network or task, with trial counts free to differ. Here we train a small GRU
(32 units) on a toy task, in a few seconds, and measure its hidden states the way the paper
measures the teacher's and the student's: effective rank, principal-subspace overlap and DSA.

The task: a context input selects one of three frequencies, and the network must produce a sine
wave of that frequency after a go pulse.
"""

import matplotlib.pyplot as plt
import numpy as np
import torch

from cabra_analysis import dsa
from cabra_analysis.rank import effective_rank
from cabra_analysis.subspace import subspace_overlap

FREQUENCIES = (1.0, 2.0, 3.0)  # Hz, one per context
T, DT, GO = 80, 0.025, 10  # steps, s per step, go pulse at step 10


def trials(n_per_context, generator):
    """Inputs (batch, T, 4): three context channels plus a go pulse, with input noise; targets (batch, T, 1)."""
    context = torch.arange(len(FREQUENCIES)).repeat_interleave(n_per_context)
    inputs = torch.zeros(len(context), T, len(FREQUENCIES) + 1)
    inputs[torch.arange(len(context)), :, context] = 1.0
    inputs[:, GO, -1] = 1.0
    inputs += 0.05 * torch.randn(inputs.shape, generator=generator)
    t = (torch.arange(T) - GO).clamp(min=0) * DT
    freq = torch.tensor(FREQUENCIES)[context]
    target = torch.sin(2 * np.pi * freq[:, None] * t[None, :]).unsqueeze(-1)
    return context, inputs, target


class Net(torch.nn.Module):
    def __init__(self, n_hidden=32):
        super().__init__()
        self.rnn = torch.nn.GRU(len(FREQUENCIES) + 1, n_hidden, batch_first=True)
        self.readout = torch.nn.Linear(n_hidden, 1)

    def forward(self, inputs):
        hidden, _ = self.rnn(inputs)  # (batch, time, units)
        return self.readout(hidden), hidden


# %%
# Train for 300 Adam steps. The initial weights are seeded inside ``fork_rng``, so torch's global
# random state is left as it was; the data come from their own generator.
with torch.random.fork_rng():
    torch.manual_seed(0)
    net = Net()
generator = torch.Generator().manual_seed(0)
optimiser = torch.optim.Adam(net.parameters(), lr=1e-2)
losses = []
for step in range(300):
    _, inputs, target = trials(4, generator)
    output, _ = net(inputs)
    loss = torch.nn.functional.mse_loss(output, target)
    optimiser.zero_grad()
    loss.backward()
    optimiser.step()
    losses.append(loss.item())
print(f"loss {losses[0]:.3f} -> {losses[-1]:.4f}")

# %%
# Record the hidden states of 20 test trials per context, as a dict of numpy arrays
# (trials, time, units), keeping the steps after the go pulse.
with torch.no_grad():
    context, inputs, target = trials(20, torch.Generator().manual_seed(1))
    output, hidden = net(inputs)
states = {f"{f:g} Hz": hidden[context == i, GO:].numpy() for i, f in enumerate(FREQUENCIES)}
print({name: x.shape for name, x in states.items()})

# %%
# The three measures, each labelled by context. ``dim`` names the axis of the dict's keys. A sine
# wave is a rotation in a plane, so each context's states should have an effective rank near 2,
# the planes of nearby frequencies should overlap more, and DSA should tell the rotation speeds
# apart.
er = effective_rank(states, n_boot=10, dim="context")
overlap = subspace_overlap(states, m=3, dim="context")
distance = dsa.compare(states, dim="context", n_delays=5, rank=15, progress=False)
print(er[["rank", "mean", "std"]].to_pandas().round(2))
print(overlap.to_pandas().round(3), f"(chance m / units = {overlap.attrs['chance']:.3f})", sep="\n")
print(distance.to_pandas().round(3))

# %%
fig, axes = plt.subplots(1, 4, figsize=(14, 3.3), layout="constrained")
axes[0].semilogy(losses, color="0.3")
axes[0].set(xlabel="Adam step", ylabel="MSE", title="training")
for i, f in enumerate(FREQUENCIES):
    first = np.flatnonzero(context.numpy() == i)[0]
    axes[1].plot(np.arange(T) * DT, output[first, :, 0], label=f"{f:g} Hz")
axes[1].set(xlabel="time (s)", title="output, one trial per context")
axes[1].legend(fontsize="small")
for ax, matrix, title in ((axes[2], overlap, "subspace overlap, m = 3"), (axes[3], distance, "DSA distance")):
    image = ax.imshow(matrix, cmap="viridis")
    ax.set(xticks=range(3), yticks=range(3), title=title)
    ax.set_xticklabels(matrix["context"].values)
    ax.set_yticklabels(matrix["context_other"].values)
    fig.colorbar(image, ax=ax, shrink=0.8)
