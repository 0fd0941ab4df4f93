"""Where the figures read from and write to, all rooted at the package (never the cwd).

Also the one error a figure raises when an input it needs has not been made yet:
:class:`MissingInput`, which names the file and the command that makes it, so
``python -m figures.make_all`` can report it and go on with the other figures.

Examples
--------
>>> from figures import paths
>>> paths.OUT_DIR.relative_to(paths.REPO_ROOT).as_posix()
'out/figures'
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any, Callable

from cabra_analysis.files import checksum_matches, write_with_checksum
from cabra_models.persistence.zoo import DATA_DIR as SHIPPED_DATA_DIR

log = logging.getLogger(__name__)

__all__ = [
    "CACHE_DIR",
    "DATA_DIR",
    "MissingInput",
    "OUT_DIR",
    "PAPER_NUMBERS",
    "REPO_ROOT",
    "cache_file",
    "cached_dataset",
    "load_verified",
    "save_verified",
    "shipped_manifests",
    "require",
]

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent
DATA_DIR = SHIPPED_DATA_DIR  # shipped checkpoints, configs, histories (cabra_models.persistence.zoo owns the path)
#: where outputs go: the checkout's root, or for an installed package the working directory
_OUT_ROOT = REPO_ROOT if (REPO_ROOT / "pyproject.toml").is_file() else Path.cwd()
OUT_DIR = _OUT_ROOT / "out" / "figures"  # rendered figures and the numbers report (git-ignored)
CACHE_DIR = _OUT_ROOT / ".cache" / "figures"  # what prepare() computes (git-ignored)
PAPER_NUMBERS = PACKAGE_DIR / "paper_numbers.toml"  # the paper's headline values, with sections


class MissingInput(FileNotFoundError):
    """An input file a figure needs does not exist yet.

    Parameters
    ----------
    path : str or Path
        The missing file.
    command : str
        The shell command that makes it.

    Examples
    --------
    >>> err = MissingInput("data/student/weights.safetensors",
    ...                    "python -m cabra_models ship-student runs/student/best.pt --dest data/student")
    >>> print(err)  # doctest: +NORMALIZE_WHITESPACE
    missing input data/student/weights.safetensors
    (make it with: python -m cabra_models ship-student runs/student/best.pt --dest data/student)
    """

    def __init__(self, path: str | Path, command: str) -> None:
        self.path = Path(path)
        self.command = command
        super().__init__(f"missing input {path} (make it with: {command})")


def require(path: str | Path, command: str) -> Path:
    """Return ``path`` if it exists, else raise :class:`MissingInput` naming ``command``.

    Parameters
    ----------
    path : str or Path
        A file a figure's ``prepare()`` reads.
    command : str
        The shell command that makes it.

    Returns
    -------
    Path

    Examples
    --------
    >>> require(PAPER_NUMBERS, "shipped with the package").name
    'paper_numbers.toml'
    """
    path = Path(path)
    if not path.exists():
        raise MissingInput(path, command)
    return path


def cache_file(name: str, config: dict[str, Any], cache_dir: Path | None = None,
               suffix: str = ".npz") -> Path:
    """Cache path for ``name`` keyed by a hash of ``config``: change a parameter, get a new file.

    Parameters
    ----------
    name : str
        Figure name, e.g. ``"fig1"``.
    config : dict
        JSON-serialisable parameters the cached result depends on.
    cache_dir : Path, optional
        Defaults to :data:`CACHE_DIR`.
    suffix : str
        File extension.

    Returns
    -------
    Path

    Examples
    --------
    >>> a = cache_file("fig1", {"n": 200}, Path("/tmp"))
    >>> b = cache_file("fig1", {"n": 100}, Path("/tmp"))
    >>> a != b and a.name.startswith("fig1-")
    True
    """
    key = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]
    return Path(cache_dir or CACHE_DIR) / f"{name}-{key}{suffix}"


def shipped_manifests(command: str, folders=("student", "teacher")) -> list[str]:
    """The ``manifest.json`` texts of shipped models (their checksums), for a cache key; a missing
    one raises :class:`MissingInput` naming ``command``. ``folders`` are under ``data/`` or absolute."""
    return [require(DATA_DIR / sub / "manifest.json", command).read_text() for sub in folders]


def cached_dataset(name: str, key: dict[str, Any], compute, cache_dir: Path | None = None, *,
                   refresh: bool = False, use_cache: bool = True):
    """The xarray Dataset ``compute()`` returns, cached as netCDF in a file keyed by ``key``
    (verified on read, written atomically: :func:`load_verified`, :func:`save_verified`).

    Examples
    --------
    >>> import tempfile, xarray as xr
    >>> d = Path(tempfile.mkdtemp())
    >>> a = cached_dataset("demo", {"n": 1}, lambda: xr.Dataset({"x": ("i", [1.0])}), d)
    >>> b = cached_dataset("demo", {"n": 1}, lambda: 1 / 0, d)  # read back, not recomputed
    >>> a.identical(b)
    True
    """
    import xarray as xr

    path = cache_file(name, key, cache_dir, suffix=".nc")
    if use_cache and not refresh:
        data = load_verified(path, lambda p: xr.load_dataset(p, engine="h5netcdf"))
        if data is not None:
            return data
    data = compute()
    if use_cache:
        save_verified(path, lambda tmp: data.to_netcdf(tmp, engine="h5netcdf"))
    return data


def save_verified(path: Path, save: Callable[[Path], Any]) -> None:
    """Write a cache file through ``save(tmp)`` atomically, with its checksum beside it, which
    :func:`load_verified` checks (:func:`cabra_analysis.files.write_with_checksum`)."""
    write_with_checksum(path, save)


def load_verified(path: Path, load: Callable[[Path], Any]) -> Any | None:
    """``load(path)`` if the cache file exists, matches its checksum and loads; else ``None`` (the caller
    recomputes), with a log line saying why when a file was there."""
    path = Path(path)
    if not path.exists():
        return None
    ok = checksum_matches(path)
    if not ok:
        log.warning("cache %s %s: recomputing it", path, "has no checksum" if ok is None else
                    "does not match its checksum (damaged)")
        return None
    try:
        return load(path)
    except Exception as err:  # a file that hashes right but does not load: an older format
        log.warning("cache %s cannot be read (%s): recomputing it", path, err)
        return None
