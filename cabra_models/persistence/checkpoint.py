"""Checkpoints that survive interruption, and shipped models that cannot run code when loaded.

Two formats:

* a *training checkpoint* (one file, ``torch.save`` of tensors and plain Python values, loaded with
  ``weights_only=True``), written atomically (temporary file, fsync, ``os.replace``), holding the
  model's config, weights, optimizer state, iteration and history: everything ``--resume`` needs;
* a *shipped model* (a folder in ``data/``): ``weights.safetensors``, ``config.json``,
  ``history.json`` and ``manifest.json`` with the SHA-256 of each file, checked on load.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from cabra_analysis.files import atomic_write_bytes, sha256_file
from cabra_models import __version__

__all__ = ["CheckpointError", "atomic_write_bytes", "atomic_write_json", "load_checkpoint", "load_shipped",
           "payload_digest", "shipped_file", "verify_digest",
           "load_weights", "save_checkpoint", "ship_model", "sha256", "weights_hash"]

FORMAT_VERSION = 1
#: what a shipped model's readers read, so what its manifest must list (history.json where there is one)
SHIPPED_FILES = ("weights.safetensors", "config.json", "history.json")


class CheckpointError(RuntimeError):
    """A checkpoint or shipped model that is missing, truncated, corrupted or of the wrong kind."""


sha256 = sha256_file  # the manifests' checksum of a file


def weights_hash(model: torch.nn.Module) -> str:
    """SHA-256 of a model's weights (every state-dict entry: name, dtype, shape and bytes, in order).

    The provenance that rollouts and cached results carry: two models hash equal exactly when
    their state dicts are equal, however they were loaded.

    Example
    -------
    >>> a, b = torch.nn.Linear(2, 3), torch.nn.Linear(2, 3)
    >>> _ = b.load_state_dict(a.state_dict())
    >>> weights_hash(a) == weights_hash(b), len(weights_hash(a))
    (True, 64)
    """
    h = hashlib.sha256()
    for name, value in model.state_dict().items():
        t = value.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)};".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically (:func:`cabra_analysis.files.atomic_write_bytes`)."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def save_checkpoint(path: str | Path, *, kind: str, config: Any, model: torch.nn.Module,
                    optimizer: torch.optim.Optimizer | None = None, **extra: Any) -> None:
    """Atomically save a training checkpoint (``config`` is a dataclass, stored as a dict)."""
    import io

    payload = {
        "format": FORMAT_VERSION,
        "kind": kind,
        "config": dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        **extra,
    }
    payload["checksum"] = payload_digest(payload)
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, kind: str) -> dict[str, Any]:
    """Load a training checkpoint of ``kind``; a missing, truncated or foreign file raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged archives
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted and cannot be read ({err})") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not a cabra checkpoint of format {FORMAT_VERSION}")
    if payload.get("kind") != kind:
        raise CheckpointError(f"{path} holds a {payload.get('kind')!r} checkpoint, expected {kind!r}")
    verify_digest(payload, path)
    return payload


def payload_digest(obj: Any) -> str:
    """SHA-256 of a checkpoint's content: every tensor's dtype, shape and bytes and every plain value,
    walked in a fixed order (the ``checksum`` entry itself left out). Any flipped byte of a weight, an
    optimizer moment or a recorded number changes it."""
    h = hashlib.sha256()

    def walk(x: Any) -> None:
        if isinstance(x, torch.Tensor):
            t = x.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            h.update(b"{")
            for k in sorted(x, key=repr):
                if k != "checksum":
                    h.update(repr(k).encode())
                    walk(x[k])
            h.update(b"}")
        elif isinstance(x, (list, tuple)):
            h.update(b"[" if isinstance(x, list) else b"(")
            for v in x:
                walk(v)
            h.update(b"]")
        else:
            h.update(f"{type(x).__name__}:{x!r};".encode())

    walk(obj)
    return h.hexdigest()


def verify_digest(payload: dict, path: str | Path, remedy: str | None = None) -> None:
    """Refuse a payload whose content does not match the ``checksum`` it was saved with (files saved
    before checksums were recorded have none and are read as they are). The message names ``remedy``,
    or for a checkpoint the other checkpoints kept beside it."""
    want = payload.get("checksum")
    if want is not None and payload_digest(payload) != want:
        path = Path(path)
        if remedy is None:
            others = [p.name for p in sorted(path.parent.glob("*.pt")) if p != path and p.name != "demonstrations.pt"]
            remedy = (f"the other checkpoint(s) kept in {path.parent}: {', '.join(others)} (copy one over "
                      f"{path.name} to resume from it)") if others else "no other checkpoint is kept in this run"
        raise CheckpointError(f"{path} does not match its checksum: the file is damaged (a flipped byte in a "
                              f"tensor or a recorded value); {remedy}")


def load_weights(model: torch.nn.Module, weights: dict[str, torch.Tensor], source: str | Path) -> torch.nn.Module:
    """Load ``weights`` into ``model`` (rebuilt from its stored config); a mismatch raises CheckpointError."""
    try:
        model.load_state_dict(weights)
    except RuntimeError as err:
        raise CheckpointError(f"{source}: weights do not fit the stored config ({err})") from err
    return model


def ship_model(folder: str | Path, *, kind: str, config: Any, model: torch.nn.Module,
               history: dict[str, Any] | None = None, info: dict[str, Any] | None = None,
               dtype: torch.dtype | None = None) -> Path:
    """Write a model for ``data/``: safetensors weights, config, history and a checksum manifest.

    ``dtype=torch.float16`` stores the floating-point weights at half precision (half the size);
    :func:`load_shipped` casts them back to float32.
    """

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    weights = {k: (v.to(dtype) if dtype is not None and v.is_floating_point() else v).detach().contiguous()
               for k, v in model.state_dict().items()}
    save_file(weights, str(folder / "weights.safetensors"),
              metadata={"kind": kind, "dtype": str(dtype or "as trained")})
    cfg = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config)
    atomic_write_bytes(folder / "config.json", json.dumps(
        {"kind": kind, "cabra_version": __version__, "config": cfg, **(info or {})}, indent=2).encode())
    files = ["weights.safetensors", "config.json"]
    if history is not None:
        atomic_write_bytes(folder / "history.json", json.dumps(history).encode())
        files.append("history.json")
    manifest = {"kind": kind, "files": {name: sha256(folder / name) for name in files}}
    atomic_write_bytes(folder / "manifest.json", json.dumps(manifest, indent=2).encode())
    return folder


def shipped_file(folder: str | Path, name: str) -> Path:
    """The path of file ``name`` of a shipped model folder, after checking it against the folder's
    manifest (for readers of one file, such as a figure reading ``history.json``)."""
    folder = Path(folder)
    manifest_path = folder / "manifest.json"
    if not manifest_path.is_file():
        raise CheckpointError(f"no shipped model at {folder} (manifest.json missing)")
    digest = json.loads(manifest_path.read_text()).get("files", {}).get(name)
    if digest is None:
        raise CheckpointError(f"{manifest_path} does not list {name}: it carries no checksum to check it against")
    path = folder / name
    if not path.is_file():
        raise CheckpointError(f"{path} is missing (listed in {manifest_path})")
    if sha256(path) != digest:
        raise CheckpointError(f"{path} does not match its checksum in {manifest_path}: corrupted or edited")
    return path


def load_shipped(folder: str | Path, kind: str) -> tuple[dict[str, Any], dict[str, torch.Tensor], str]:
    """Verify a shipped model's checksums; returns (config.json contents, weights, weights SHA-256)."""
    folder = Path(folder)
    manifest_path = folder / "manifest.json"
    if not manifest_path.is_file():
        raise CheckpointError(f"no shipped model at {folder} (manifest.json missing)")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("kind") != kind:
        raise CheckpointError(f"{folder} holds a {manifest.get('kind')!r} model, expected {kind!r}")
    unlisted = [name for name in SHIPPED_FILES if name not in manifest.get("files", {})
                and (name != "history.json" or (folder / name).exists())]
    if unlisted:
        raise CheckpointError(f"{manifest_path} does not list {unlisted}: every file the loader reads must carry "
                              f"its checksum (ship the model again with ship-teacher / ship-student)")
    for name, digest in manifest["files"].items():
        path = folder / name
        if not path.is_file():
            raise CheckpointError(f"{path} is missing (listed in {manifest_path})")
        if sha256(path) != digest:
            raise CheckpointError(f"{path} does not match its checksum in {manifest_path}: corrupted or edited")
    info = json.loads((folder / "config.json").read_text())
    weights = {k: v.to(torch.float32) if v.dtype == torch.float16 else v
               for k, v in load_file(str(folder / "weights.safetensors")).items()}
    return info, weights, manifest["files"]["weights.safetensors"]
