"""The over-training figure's points: which transfer runs become which (seed, iteration), and the
rank correlation it reports."""
import json

import numpy as np
import pytest
import xarray as xr

from figures.over_training import OverTraining, transfer_points


def _runs(finals: dict[str, list[float]], steps: int = 3) -> xr.Dataset:
    """A transfer dataset of soft two-petal runs whose last-step loss is ``finals[network]`` per seed."""
    nets = list(finals)
    loss = np.full((len(nets), 1, 1, 2, steps + 1), 0.5)
    loss[:, 0, 0, :, steps] = [finals[n] for n in nets]
    return xr.Dataset({"loss": (("network", "target", "variant", "seed", "step"), loss)},
                      coords={"network": nets, "target": ["two_petal"], "variant": ["soft"], "seed": [0, 1],
                              "step": np.arange(steps + 1)},
                      attrs={"steps_per_target": json.dumps({"two_petal": steps})})


def test_points_come_from_snapshots_and_each_seeds_shipped_weights():
    shipped = _runs({"teacher": [0.04, 0.04], "student": [0.006, 0.008]})
    seeds = _runs({"seed1": [0.01, 0.03], "seed2": [0.02, 0.02]})
    over = _runs({"seed2@500": [0.1, 0.3], "seed1@1000": [0.05, 0.05]})
    pts = transfer_points(over, shipped, seeds, {0: 6750, 1: 6750, 2: 6750})
    assert [(s, i) for s, i, _, _ in pts] == [(0, 6750), (1, 1000), (1, 6750), (2, 500), (2, 6750)]
    mean, sd = pts[3][2:]
    assert mean == pytest.approx(0.2) and sd == pytest.approx(np.std([0.1, 0.3], ddof=1))
    # a seed not shipped yet has no final point, only its snapshots
    assert [(s, i) for s, i, _, _ in transfer_points(over, shipped, seeds, {0: 6750})] == \
        [(0, 6750), (1, 1000), (2, 500)]
    with pytest.raises(ValueError, match="seed<N>@<iteration>"):
        transfer_points(_runs({"seed2-500": [0.1, 0.1]}), shipped, None, {0: 6750})


def test_the_rank_correlation_needs_three_points_with_tracking():
    points = xr.Dataset({"transfer": ("point", [0.01, 0.02, 0.03, 0.5]), "heldout": ("point", [0.1, 0.2, 0.3, np.nan]),
                         "transfer_sd": ("point", [0.0] * 4)},
                        coords={"seed": ("point", [1, 1, 1, 2]), "iteration": ("point", [500, 1000, 1500, 500])})
    rho, n = OverTraining({}, points, 0.04).spearman()
    assert (rho, n) == (pytest.approx(1.0), 3)
    rho, n = OverTraining({}, points.isel(point=[0, 3]), 0.04).spearman()
    assert np.isnan(rho) and n == 1
