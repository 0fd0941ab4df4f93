"""Transfer results as xarray: where they ship, saving and loading them, merging result sets made in
parts, and the numbers read from them.

Nothing here uses torch (an import-linter contract in ``pyproject.toml`` keeps it so; the one import
it lets through is the data location, :data:`cabra_models.persistence.zoo.DATA_DIR`): the functions
take and return ``xarray.Dataset`` objects with the dims ``network``, ``target``, ``variant``,
``seed``, ``step``, ``sample``, ``trial_step``, ``interface`` and ``xy``
(:func:`cabra_models.experiments.transfer.transfer_dataset` makes them), so what reads results (a
figure, a report) depends on none of the optimisation.

Each invocation of ``python -m cabra_models transfer`` records in the attrs what it ran (``ran``:
its networks, targets and variants), its command line and its wall time; when result sets merge,
each one's record is kept in ``attrs["parts"]`` (:func:`recorded_parts`).
"""
from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.ndimage import gaussian_filter1d, median_filter

from cabra_analysis.dims import XY
from cabra_analysis.files import checksum_file, checksum_matches, write_with_checksum
from cabra_models.persistence.zoo import DATA_DIR

__all__ = [
    "ABLATION_TRANSFER_FILE",
    "COMMAND",
    "OVER_TRAINING_FILE",
    "SEED_TRANSFER_FILE",
    "TRANSFER_DIR",
    "TRANSFER_FILE",
    "drop_networks",
    "format_transfer_report",
    "load_transfer",
    "merge_conflict",
    "merge_transfer",
    "recorded_parts",
    "save_transfer",
    "smooth_curve",
    "summarise",
]

#: the shipped results (the zoo's data folder, :data:`cabra_models.persistence.zoo.DATA_DIR`)
TRANSFER_DIR = DATA_DIR / "transfer"
TRANSFER_FILE = TRANSFER_DIR / "transfer.nc"
#: the shipped ablation students' runs (network = the ablation's name)
ABLATION_TRANSFER_FILE = TRANSFER_DIR / "ablations.nc"
#: the shipped student's extra training seeds' runs (network = seed<N>)
SEED_TRANSFER_FILE = TRANSFER_DIR / "student_seeds.nc"
#: the headline seeds' weight snapshots taken during training (networks ``seed<N>@<iteration>``)
OVER_TRAINING_FILE = TRANSFER_DIR / "over_training.nc"
#: the command that makes :data:`TRANSFER_FILE`
COMMAND = "python -m cabra_models transfer --out data/transfer/transfer.nc"

#: attrs of one invocation, kept per part (``attrs["parts"]``) when datasets merge: the command line,
#: its wall time and what it ran (``{"networks": [...], "targets": [...], "variants": [...]}``)
_RUN_ATTRS = ("command", "wall_seconds", "ran")


def save_transfer(ds: xr.Dataset, path: str | Path = TRANSFER_FILE) -> Path:
    """Write the dataset as compressed netCDF (h5netcdf), atomically, with its checksum beside it
    (``<name>.sha256``, checked by :func:`load_transfer`)."""
    path = Path(path)
    ds = ds.copy()
    for var in ds.variables.values():  # a loaded file's encodings (fixed string widths) would truncate longer names
        var.encoding = {}
    enc = {v: {"zlib": True, "complevel": 9, "shuffle": True} for v in ds.data_vars}
    write_with_checksum(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf", encoding=enc, invalid_netcdf=False))
    return path


def load_transfer(path: str | Path = TRANSFER_FILE) -> xr.Dataset:
    """The transfer dataset written by :func:`save_transfer` (loaded into memory, file closed); a file
    that does not match its checksum is refused (one without a checksum is read as it is)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no transfer results at {path} (make them with: {COMMAND})")
    if checksum_matches(path) is False:
        raise ValueError(f"transfer results {path} do not match their checksum ({checksum_file(path).name}): the "
                         f"file is damaged or was changed by hand; restore it, or rerun the transfer ({COMMAND})")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def _part(attrs: Mapping) -> dict:
    """One invocation's record from a dataset's attrs (``ran`` decoded from its JSON)."""
    return {k: json.loads(attrs[k]) if k == "ran" else attrs[k] for k in _RUN_ATTRS if k in attrs}


def recorded_parts(attrs: Mapping) -> list[dict]:
    """The invocations that made a dataset: its merged ``parts``, or itself as the one part.

    Example
    -------
    >>> recorded_parts({"command": "python -m cabra_models transfer", "ran": '{"networks": ["teacher"]}'})
    [{'command': 'python -m cabra_models transfer', 'ran': {'networks': ['teacher']}}]
    """
    return json.loads(attrs["parts"]) if attrs.get("parts") else [_part(attrs)]


def drop_networks(ds: xr.Dataset, names: Iterable[str]) -> xr.Dataset:
    """``ds`` without the runs of the networks ``names`` (every target and variant), their weights'
    hashes and the recorded invocations that ran only them: what ``transfer --append --replace``
    does before merging the runs of a re-shipped network.

    Example
    -------
    >>> from cabra_models.experiments.transfer import TransferConfig, run_transfer
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> nets = {"teacher": Teacher(TeacherConfig(n_hidden=8)), "other": Teacher(TeacherConfig(n_hidden=8))}
    >>> ds = run_transfer(nets, targets=["two_petal"], variants=["soft"], seeds=[0], config=TransferConfig(steps=1),
    ...                   progress=False)
    >>> kept = drop_networks(ds, ["other"])
    >>> kept.network.values.tolist(), "weights_hash_other" in kept.attrs
    (['teacher'], False)
    """
    names = set(names)
    keep = [n for n in ds.network.values.tolist() if n not in names]
    if not keep:
        raise ValueError(f"dropping {sorted(names)} would leave no runs (the results hold "
                         f"{ds.network.values.tolist()})")
    out = ds.sel(network=keep)
    attrs = {k: v for k, v in ds.attrs.items() if k not in {f"weights_hash_{n}" for n in names}}
    if "parts" in attrs:  # a part that ran only dropped networks goes; one that does not say what it ran stays
        attrs["parts"] = json.dumps([p for p in json.loads(attrs["parts"])
                                     if not (p.get("ran", {}).get("networks") and set(p["ran"]["networks"]) <= names)])
    elif "ran" in attrs:
        ran = json.loads(attrs["ran"])
        attrs["ran"] = json.dumps({**ran, "networks": [n for n in ran["networks"] if n not in names]})
    out.attrs = attrs
    return out


def merge_conflict(old_attrs: Mapping, new_attrs: Mapping) -> str | None:
    """Why two transfer result sets (their attrs) cannot merge, or None. Only the keys ``new_attrs``
    holds are compared, so a run can be checked against a file before it is made
    (:func:`cabra_models.experiments.transfer.run_identity` gives them).

    Example
    -------
    >>> merge_conflict({"seeds": "[0, 1]", "weights_hash_teacher": "a"}, {"weights_hash_teacher": "b"})
    'different networks (weights_hash_teacher differs: the network was re-shipped; replace its runs)'
    """
    for key in ("settings", "seeds", "go_step", "movement_steps", "segment_bounds"):
        if key in new_attrs and old_attrs.get(key) != new_attrs[key]:
            return f"different {key}: {old_attrs.get(key)} vs {new_attrs[key]}"
    for key in set(old_attrs) & set(new_attrs):
        if key.startswith("weights_hash_") and old_attrs[key] != new_attrs[key]:
            return f"different networks ({key} differs: the network was re-shipped; replace its runs)"
    return None


def merge_transfer(old: xr.Dataset, new: xr.Dataset) -> xr.Dataset:
    """One dataset from two transfer result sets with the same settings, seeds and networks' weights
    (checked): the union of their (network, target, variant) runs, ``new`` winning where both hold
    one. The commands and wall times of the parts are kept as a list in ``attrs["parts"]``.

    Example
    -------
    >>> from cabra_models.experiments.transfer import TransferConfig, run_transfer
    >>> from cabra_models.networks.teacher import Teacher, TeacherConfig
    >>> net = Teacher(TeacherConfig(n_hidden=8))
    >>> cfg = TransferConfig(steps=1)
    >>> a = run_transfer({"teacher": net}, targets=["two_petal"], variants=["soft"], seeds=[0], config=cfg, progress=False)
    >>> b = run_transfer({"teacher": net}, targets=["butterfly"], variants=["soft"], seeds=[0], config=cfg, progress=False)
    >>> merge_transfer(a, b).target.values.tolist()
    ['two_petal', 'butterfly']
    """
    conflict = merge_conflict(old.attrs, new.attrs)
    if conflict:
        raise ValueError(f"cannot merge transfer results with {conflict}")
    merged = new.combine_first(old)
    order = lambda dim: list(dict.fromkeys(old[dim].values.tolist() + new[dim].values.tolist()))
    merged = merged.reindex(network=order("network"), target=order("target"), variant=order("variant"))
    steps = {**json.loads(old.attrs["steps_per_target"]), **json.loads(new.attrs["steps_per_target"])}
    parts = recorded_parts(old.attrs) + recorded_parts(new.attrs)
    attrs = {**old.attrs, **new.attrs, "steps_per_target": json.dumps(steps), "parts": json.dumps(parts)}
    for k in _RUN_ATTRS:
        attrs.pop(k, None)
    merged.attrs = attrs
    if "seconds_per_step" in merged:
        merged["seconds_per_step"] = merged["seconds_per_step"].astype(np.float64)
    return merged


def smooth_curve(loss: np.ndarray, *, median: int = 25, sigma: float = 8.0) -> np.ndarray:
    """The paper's smoothing of a straight-through loss curve along the last axis: a median filter of
    window ``median``, then a Gaussian of ``sigma`` steps (scipy.ndimage, edge mode "nearest").

    Example
    -------
    >>> float(smooth_curve(np.r_[np.ones(30), 5.0, np.ones(30)]).max().round(9))   # the outlier is gone
    1.0
    """
    x = np.asarray(loss, dtype=np.float64)
    size = [1] * x.ndim
    size[-1] = median
    return gaussian_filter1d(median_filter(x, size=size, mode="nearest"), sigma, axis=-1, mode="nearest")


def summarise(ds: xr.Dataset) -> dict:
    """Per (target, variant): each network's final / last-50 mean / best hand L1 (whole trial) and the
    final policy's hand L1 over the movement only, mean and std over seeds, and the teacher / student
    ratio of the seed means. Configurations that were not run (all NaN) are left out.

    Returns {(target, variant): {"final": {...}, "last50": {...}, "best": {...}, "movement": {...}}},
    each metric {network: (mean, std), "ratio": teacher mean / student mean}.
    """
    out = {}
    steps = json.loads(ds.attrs["steps_per_target"])
    for target in ds.target.values.tolist():
        n = steps[target]
        for variant in ds.variant.values.tolist():
            curve = ds["loss"].sel(target=target, variant=variant).isel(step=slice(0, n + 1))
            if bool(curve.isnull().all()):
                continue
            go, T = int(ds.attrs["go_step"]), int(ds.attrs["movement_steps"])
            moving = {"sample": slice(go + 1, go + 1 + T)}  # the samples after each movement step
            err = abs(ds["hand"].sel(target=target, variant=variant).isel(**moving)
                      - ds["target_path"].sel(target=target).isel(**moving)).sum(XY, skipna=False).mean("sample")
            metrics = {"final": curve.isel(step=n), "last50": curve.isel(step=slice(n - 49, n + 1)).mean("step"),
                       "best": curve.min("step"), "movement": err}
            entry = {}
            for m, da in metrics.items():
                row = {net: (float(da.sel(network=net).mean("seed")), float(da.sel(network=net).std("seed", ddof=1)))
                       for net in ds.network.values.tolist() if not bool(da.sel(network=net).isnull().all())}
                if "teacher" in row and "student" in row and row["student"][0] > 0:
                    row["ratio"] = row["teacher"][0] / row["student"][0]
                entry[m] = row
            out[target, variant] = entry
    return out


def format_transfer_report(ds: xr.Dataset) -> str:
    """The transfer results as a text report: per target and variant, each network's hand L1 (mean +-
    std over seeds; final, last50, best and movement), the teacher/student ratio, the seconds per
    optimisation step, and each recorded part's wall time and command (what ``transfer`` prints)."""
    table = summarise(ds)
    nets = ds.network.values.tolist()
    lines = [f"\nhand L1 (m), mean +- std over {ds.sizes['seed']} seeds (final, last50, best: whole trial; "
             f"movement: the final policy over the movement only)"]
    head = f"{'target':<10} {'variant':<8} {'metric':<8}" + "".join(f" {n:>17}" for n in nets)
    lines.append(head + (f" {'teacher/student':>16}" if len(nets) == 2 else ""))
    for (target, variant), entry in table.items():
        for metric in (("final", "movement") if variant == "soft" else ("final", "last50", "best", "movement")):
            row = entry[metric]
            line = f"{target:<10} {variant:<8} {metric:<8}" + "".join(
                f" {row[n][0]:>8.4f} +- {row[n][1]:.4f}" if n in row else f" {'-':>17}" for n in nets)
            lines.append(line + (f" {row['ratio']:>16.2f}" if "ratio" in row else ""))
    sec = ds["seconds_per_step"]
    lines.append(f"\nseconds per optimisation step ({ds.sizes['seed']} seeds as one batch):")
    for n in nets:
        per = {f"{t}/{v}": float(sec.sel(network=n, target=t, variant=v)) for t in ds.target.values.tolist()
               for v in ds.variant.values.tolist()}
        lines.append(f"  {n}: " + ", ".join(f"{k} {x:.3f}" for k, x in per.items() if not math.isnan(x)))
    for part in recorded_parts(ds.attrs):
        if "wall_seconds" in part:
            lines.append(f"wall time {part['wall_seconds']:.0f} s: {part.get('command', '')}")
    return "\n".join(lines)
