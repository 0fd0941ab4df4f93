r"""Figure 1 (``fig:logiaco``): adapter banks as thalamocortical loops.

The linear model of Logiaco, Abbott & Escola (2021): cortex ``tau dh/dt = -h + (J0 + u_k v_k^T) h``
where thalamic unit ``k`` reads the cortex through ``v_k`` and projects back through ``u_k``. Each
of four rank-one motifs is designed (:func:`cabra_models.networks.logiaco.place_conjugate_pair`, matrix
determinant lemma, minimum-norm ``v_k``) so that ``J0 + u_k v_k^T`` has a conjugate eigenvalue pair
at ``1 +- i 2 pi f_k tau``: a mode that oscillates at ``f_k`` Hz without growing or decaying.

Panels
------
A
    Schematic of the loop, drawn with matplotlib patches: cortex (``J0``), four thalamic units,
    the readouts ``v_k^T`` (cortex -> thalamus) and projections ``u_k`` (thalamus -> cortex), and
    basal-ganglia selection of one unit (unit 2 shown engaged, the others faded).
B
    Complex plane: eigenvalues of ``J0`` (gray), the four targets on ``Re(lambda) = 1`` (stars),
    the achieved pair of each motif (open circles) and, lightly, the full spectrum of each
    ``J0 + u_k v_k^T``. A rank-one loop moves more than the targeted pair: the other ``N - 2``
    eigenvalues shift too, which is why they are drawn. They all stay left of ``Re = 1``
    (checked in ``prepare`` and in the tests), so every mode but the placed pair decays.
C
    Cortical activity ``r^T h(t)`` on one fixed random unit readout ``r`` for each motif, from
    the same initial state, one trace per motif, each scaled to unit peak in the window shown.

Choices where the paper is silent
---------------------------------
- ``N = 200`` cortical units, ``tau = 10 ms``, frequencies 2, 4, 6, 8 Hz, ``seed = 0``.
- ``J0_ij ~ N(0, g^2 / N)`` with gain ``g = 0.8``, not 1: at ``g = 1`` the bulk of the spectrum
  reaches ``Re = 1``, and after the rank-one perturbation some other eigenvalue sits at or past
  the line (with this construction, seeds 0, 1, 2 give a largest non-placed ``Re`` over the
  four motifs of 0.97, 1.05 and 0.995), so the placed pair would not be the only mode that
  survives. With ``g = 0.8`` it is at most 0.78 over the four motifs (reported as
  ``fig1_max_real_rest``), so every other mode decays with time constant
  ``<= tau / 0.22 ~ 45 ms``. :func:`compute` raises if any motif breaks this.
- ``u_k``: independent random unit vectors (only their direction matters; ``v_k`` scales
  inversely). ``v_k``: the minimum-norm solution. Readout ``r`` and initial state ``h0``: random
  unit vectors. All four come from independent streams of one ``numpy.random.SeedSequence``.
- Simulation: the exact propagator ``expm((J - I) dt / tau)`` with ``dt = 1 ms`` for 4.5 s. The
  first 0.5 s is transient; the frequency of each trace is measured on the remaining 4 s (FFT
  bin 0.25 Hz, so the four targets fall on bins), both as the largest FFT bin and by quadratic
  peak interpolation.
- Panel C shows the second after the transient (0.5-1.5 s after motif onset; the decaying
  modes dominate the first ~0.3 s from a random ``h0``); the four motifs are shown as separate
  traces (not switched in sequence). Because the placed modes sit exactly on ``Re = 1``, each
  oscillation is marginally stable: its amplitude is constant, set by ``h0``'s projection on
  the mode.

Examples
--------
>>> data = prepare(cache_dir=None, refresh=True, use_cache=False)
>>> bool(data.placement_error.max() < 1e-9)
True
>>> fig = draw(data)
>>> len(fig.axes)
3
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerTuple
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch, FancyBboxPatch

from cabra_models.networks import logiaco
from figures import style
from figures.numbers import Number
from figures.paths import CACHE_DIR, cache_file, load_verified, save_verified

__all__ = ["Fig1Config", "Fig1Data", "draw", "numbers", "panel_eigenvalues", "panel_readout",
           "panel_schematic", "prepare"]

log = logging.getLogger(__name__)
NAME = "fig1"
CACHE_VERSION = 1  # bump when compute() changes what it returns for the same config


@dataclass(frozen=True)
class Fig1Config:
    """Parameters of Figure 1 (see the module docstring for why these values).

    Examples
    --------
    >>> Fig1Config().freqs_hz
    (2.0, 4.0, 6.0, 8.0)
    """

    n: int = 200  # cortical units
    gain: float = 0.8  # J0_ij ~ N(0, gain^2 / n)
    tau: float = 0.010  # s
    freqs_hz: tuple[float, ...] = (2.0, 4.0, 6.0, 8.0)
    seed: int = 0
    dt: float = 0.001  # s
    duration: float = 4.5  # s simulated
    transient: float = 0.5  # s discarded before measuring frequency
    show: float = 1.0  # s drawn in panel C


@dataclass
class Fig1Data:
    """Everything Figure 1 draws (what :func:`prepare` computes and caches).

    Attributes
    ----------
    config : Fig1Config
    eig_J0 : ndarray, (N,) complex
    targets, achieved : ndarray, (K,) complex
    eig_motif : ndarray, (K, N) complex — spectrum of each ``J0 + u_k v_k^T``
    placement_error : ndarray, (K,) — largest ``|lambda - target|`` over the placed pair
    lemma_residual : ndarray, (K,) — ``|v_k^T (target I - J0)^-1 u_k - 1|``
    max_real_rest : ndarray, (K,) — largest real part among the non-placed eigenvalues
    t : ndarray, (T,) s
    readout : ndarray, (K, T) — ``r^T h(t)`` per motif
    fft_freq, peak_freq : ndarray, (K,) Hz — largest FFT bin; interpolated peak
    fft_bin : float, Hz
    """

    config: Fig1Config
    eig_J0: np.ndarray
    targets: np.ndarray
    achieved: np.ndarray
    eig_motif: np.ndarray
    placement_error: np.ndarray
    lemma_residual: np.ndarray
    max_real_rest: np.ndarray
    t: np.ndarray
    readout: np.ndarray
    fft_freq: np.ndarray
    peak_freq: np.ndarray
    fft_bin: float
    _arrays: tuple[str, ...] = field(default=(
        "eig_J0", "targets", "achieved", "eig_motif", "placement_error", "lemma_residual",
        "max_real_rest", "t", "readout", "fft_freq", "peak_freq"), repr=False)

    def save(self, path: Path) -> None:
        """Write to ``.npz`` (no pickle)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:  # a file object: numpy adds no ".npz" to a temporary's name
            np.savez(f, config=json.dumps(asdict(self.config)), fft_bin=self.fft_bin,
                     **{k: getattr(self, k) for k in self._arrays})

    @classmethod
    def load(cls, path: Path) -> "Fig1Data":
        """Read what :meth:`save` wrote."""
        with np.load(path, allow_pickle=False) as z:
            cfg = json.loads(str(z["config"]))
            cfg["freqs_hz"] = tuple(cfg["freqs_hz"])
            arrays = {k: z[k] for k in cls.__dataclass_fields__["_arrays"].default}
            return cls(config=Fig1Config(**cfg), fft_bin=float(z["fft_bin"]), **arrays)


def compute(config: Fig1Config = Fig1Config()) -> Fig1Data:
    """Build the cortex and motifs, check the spectra, simulate and measure each motif.

    Parameters
    ----------
    config : Fig1Config

    Returns
    -------
    Fig1Data

    Raises
    ------
    RuntimeError
        If a non-placed eigenvalue of some motif reaches ``Re >= 1`` (the oscillation would not
        be the surviving mode; pick another gain or seed).

    Examples
    --------
    >>> d = compute(Fig1Config(n=60, duration=2.5, transient=0.5))
    >>> d.readout.shape
    (4, 2501)
    """
    c = config
    s_j0, s_u, s_r, s_h = (np.random.default_rng(s)
                           for s in np.random.SeedSequence(c.seed).spawn(4))
    J0 = logiaco.random_cortex(c.n, c.gain, seed=s_j0)
    targets = np.array([logiaco.oscillation_eigenvalue(f, c.tau) for f in c.freqs_hz])
    motifs = logiaco.design_motifs(J0, targets, seed=s_u)
    r = s_r.normal(size=c.n)
    r /= np.linalg.norm(r)
    h0 = s_h.normal(size=c.n)
    h0 /= np.linalg.norm(h0)

    n_steps = int(round(c.duration / c.dt))
    start = int(round(c.transient / c.dt))
    t = np.arange(n_steps + 1) * c.dt
    K = len(targets)
    eig_motif = np.empty((K, c.n), complex)
    achieved = np.empty(K, complex)
    err, resid, rest = np.empty(K), np.empty(K), np.empty(K)
    readout = np.empty((K, n_steps + 1))
    fft_freq, peak_freq = np.empty(K), np.empty(K)
    fft_bin = np.nan
    for k in range(K):
        J = motifs.matrix(k)
        rep = logiaco.spectrum_report(J, targets[k])
        eig_motif[k], achieved[k] = rep["eigvals"], rep["achieved"]
        err[k], rest[k] = rep["placement_error"], rep["max_real_rest"]
        resid[k] = abs(logiaco.placement_residual(J0, motifs.U[k], motifs.V[k], targets[k]))
        if rest[k] >= 1.0:
            raise RuntimeError(f"motif {k + 1}: a non-placed eigenvalue has Re = {rest[k]:.3f} "
                               f">= 1; choose another gain or seed")
        readout[k] = logiaco.simulate(J, h0, c.tau, c.dt, n_steps) @ r  # (time,)
        window = readout[k, start:n_steps]
        fft_freq[k], fft_bin = logiaco.dominant_frequency(window, c.dt)
        peak_freq[k] = logiaco.peak_frequency(window, c.dt)
        log.debug("motif %d: |dlambda| = %.2e, f = %.3f Hz", k + 1, err[k], peak_freq[k])
    return Fig1Data(config=c, eig_J0=np.linalg.eigvals(J0), targets=targets, achieved=achieved,
                    eig_motif=eig_motif, placement_error=err, lemma_residual=resid,
                    max_real_rest=rest, t=t, readout=readout, fft_freq=fft_freq,
                    peak_freq=peak_freq, fft_bin=fft_bin)


def prepare(cache_dir: Path | None = CACHE_DIR, refresh: bool = False,
            config: Fig1Config = Fig1Config(), use_cache: bool = True) -> Fig1Data:
    """Figure 1's data, from the cache when it is there (keyed by ``config``).

    Parameters
    ----------
    cache_dir : Path, optional
        Cache folder (default ``.cache/figures`` at the repository root).
    refresh : bool
        Recompute and overwrite the cache.
    config : Fig1Config
    use_cache : bool
        ``False`` neither reads nor writes a cache file.

    Returns
    -------
    Fig1Data

    Examples
    --------
    >>> import tempfile
    >>> d = prepare(Path(tempfile.mkdtemp()))
    >>> d.targets.size
    4
    """
    path = cache_file(NAME, {**asdict(config), "version": CACHE_VERSION}, cache_dir)
    hit = load_verified(path, Fig1Data.load) if use_cache and not refresh else None
    if hit is not None:
        log.debug("fig1: cache %s", path)
        return hit
    data = compute(config)
    if use_cache:
        save_verified(path, data.save)
    return data


# ---------------------------------------------------------------- panels

def _arrow(ax: Axes, start, end, color, lw=1.0, alpha=1.0, rad=0.0, ls="-") -> None:
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=7, color=color,
                                 lw=lw, alpha=alpha, linestyle=ls,
                                 connectionstyle=f"arc3,rad={rad}", shrinkA=0, shrinkB=0))


def panel_schematic(ax: Axes, n_motifs: int = 4, selected: int = 1) -> None:
    """A: cortex ``J0``, thalamic units with readouts ``v_k`` and projections ``u_k``, selection.

    Parameters
    ----------
    ax : Axes
    n_motifs : int
        Thalamic units drawn.
    selected : int
        Index of the unit shown engaged by the basal ganglia (the others are faded).

    Examples
    --------
    >>> fig = Figure(); panel_schematic(fig.add_subplot())
    """
    colors = style.motif_colors(n_motifs)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.axis("off")
    # cortex, with its recurrence J0
    cx, cy, cr = 0.22, 0.45, 0.19
    ax.add_patch(Circle((cx, cy), cr, fc="0.93", ec="0.3", lw=0.8))
    ax.text(cx, cy + 0.045, "cortex", ha="center", va="center")
    ax.text(cx, cy - 0.05, r"$\mathbf{J}_0$", ha="center", va="center", fontsize=8)
    _arrow(ax, (cx - 0.07, cy - cr * 0.96), (cx + 0.07, cy - cr * 0.96), "0.3", rad=1.4)
    # thalamic units: readout v_k^T (cortex -> thalamus, dashed) above, projection u_k below
    tx, trad = 0.68, 0.045
    ys = np.linspace(0.86, 0.12, n_motifs)
    for k, (y, col) in enumerate(zip(ys, colors)):
        on = k == selected
        a = 1.0 if on else 0.3
        ax.add_patch(Circle((tx, y), trad, fc=col, ec="0.2", lw=0.6, alpha=a))
        ax.text(tx, y, f"{k + 1}", ha="center", va="center", fontsize=6, color="white",
                fontweight="bold")
        ang = np.arctan2(y - cy, tx - cx)
        nrm = np.array([-np.sin(ang), np.cos(ang)]) * 0.018  # perpendicular offset
        p0 = np.array([cx + cr * np.cos(ang), cy + cr * np.sin(ang)])
        p1 = np.array([tx - trad * np.cos(ang), y - trad * np.sin(ang)])
        _arrow(ax, p0 + nrm, p1 + nrm, col, alpha=a, ls="--")
        _arrow(ax, p1 - nrm, p0 - nrm, col, alpha=a, lw=1.4 if on else 1.0)
        if on:
            mid = p0 + 0.6 * (p1 - p0)
            ax.text(*(mid + nrm * 4.2), r"$\mathbf{v}_k^\top$", ha="center", va="center",
                    color=col, fontsize=7)
            ax.text(*(mid - nrm * 4.2), r"$\mathbf{u}_k$", ha="center", va="center",
                    color=col, fontsize=7)
    ax.text(tx, ys[-1] - trad - 0.025, "thalamus", ha="center", va="top", fontsize=6,
            color="0.3")
    # basal ganglia select one unit
    bx, by = 0.93, ys[selected]
    ax.add_patch(FancyBboxPatch((bx - 0.05, 0.12), 0.1, 0.74, boxstyle="round,pad=0.01",
                                fc="white", ec="0.3", lw=0.8))
    ax.text(bx, 0.49, "basal ganglia: select $k$", rotation=90, ha="center", va="center",
            fontsize=6)
    _arrow(ax, (bx - 0.06, by), (tx + trad + 0.01, by), "0.2")
    ax.set_title(r"$\tau\,d\mathbf{h}/dt = -\mathbf{h} + (\mathbf{J}_0 + "
                 r"\mathbf{u}_k\mathbf{v}_k^\top)\,\mathbf{h}$", fontsize=7, pad=2)


def panel_eigenvalues(ax: Axes, data: Fig1Data) -> None:
    """B: spectra of ``J0`` and of each motif, targets and achieved pairs.

    Examples
    --------
    >>> fig = Figure(); panel_eigenvalues(fig.add_subplot(), prepare(use_cache=False))
    """
    c = data.config
    colors = style.motif_colors(len(data.targets))
    ax.axvline(1.0, color="0.4", lw=0.6, ls="--", zorder=0)
    ax.text(1.06, -0.95, r"Re$\,\lambda = 1$", fontsize=6, color="0.35", va="bottom",
            ha="left")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(c.gain * np.cos(th), c.gain * np.sin(th), color="0.75", lw=0.5, ls=":", zorder=0)
    ax.text(-c.gain * 0.74, -c.gain * 0.74, rf"$|\lambda| = {c.gain:g}$", fontsize=6,
            color="0.5", ha="right", va="top")
    for k, col in enumerate(colors):
        ev = data.eig_motif[k]
        ax.scatter(ev.real, ev.imag, s=1.5, color=col, alpha=0.3, lw=0, zorder=1)
    ax.scatter(data.eig_J0.real, data.eig_J0.imag, s=3, color=style.BASE_COLOR, lw=0, zorder=2,
               label=r"$\mathbf{J}_0$")
    for k, (col, lam, got, f) in enumerate(zip(colors, data.targets, data.achieved, c.freqs_hz)):
        pair_t = np.array([lam, np.conj(lam)])
        pair_a = np.array([got, np.conj(got)])
        ax.scatter(pair_t.real, pair_t.imag, marker="*", s=45, color=col, ec="k", lw=0.3,
                   zorder=4, label="target" if k == 0 else None)
        ax.scatter(pair_a.real, pair_a.imag, marker="o", s=55, fc="none", ec=col, lw=0.8,
                   zorder=3, label="achieved pair" if k == 0 else None)
        ax.text(1.13, lam.imag, f"{f:g} Hz", fontsize=6, va="center", ha="left", color=col)
    handles, labels = ax.get_legend_handles_labels()
    cloud = tuple(Line2D([], [], ls="none", marker="o", ms=2, color=col, alpha=0.6)
                  for col in colors)
    handles.append(cloud)
    labels.append(r"$\mathbf{J}_0 + \mathbf{u}_k\mathbf{v}_k^\top$, all")
    ax.set_xlim(-1.05, 1.45)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.set_xlabel(r"Re $\lambda$")
    ax.set_ylabel(r"Im $\lambda$")
    ax.set_xticks([-1, 0, 1])
    ax.set_yticks([-1, 0, 1])
    ax.legend(handles, labels, loc="lower left", bbox_to_anchor=(-0.02, 1.0), ncol=2,
              handletextpad=0.3, columnspacing=0.8, borderaxespad=0.0,
              handler_map={tuple: HandlerTuple(ndivide=None, pad=0.0)})


def panel_readout(ax: Axes, data: Fig1Data) -> None:
    """C: readout ``r^T h(t)`` of each motif after the transient, scaled to unit peak, stacked.

    Examples
    --------
    >>> fig = Figure(); panel_readout(fig.add_subplot(), prepare(use_cache=False))
    """
    c = data.config
    colors = style.motif_colors(len(data.targets))
    shown = (data.t >= c.transient - 1e-12) & (data.t <= c.transient + c.show + 1e-12)
    gap = 2.6
    for k, (col, f) in enumerate(zip(colors, c.freqs_hz)):
        x = data.readout[k]
        x = x / np.abs(x[shown]).max()
        off = (len(colors) - 1 - k) * gap
        ax.plot(data.t[shown] * 1e3, x[shown] + off, color=col, lw=0.9)
        ax.text((c.transient + c.show * 1.01) * 1e3, off, f"motif {k + 1}\n{f:g} Hz", fontsize=6, color=col,
                va="center", ha="left")
    ax.set_xlim(c.transient * 1e3, (c.transient + c.show) * 1e3)
    ax.set_ylim(-1.6, (len(colors) - 1) * gap + 1.6)
    ax.set_yticks([])
    ax.spines["left"].set_visible(False)
    ax.set_xlabel("time after motif onset (ms)")
    ax.set_ylabel(r"readout $\mathbf{r}^\top\mathbf{h}(t)$ (scaled)")


def draw(data: Fig1Data) -> Figure:
    """Figure 1: schematic (A), eigenvalues (B), readout traces (C).

    Examples
    --------
    >>> draw(prepare(use_cache=False)).get_size_inches().round(1).tolist()
    [7.2, 2.5]
    """
    with style.figure_style():
        fig = Figure(figsize=(style.DOUBLE_COLUMN, 2.5))
        gs = fig.add_gridspec(1, 3, width_ratios=[1.0, 1.15, 1.35], wspace=0.35,
                              left=0.02, right=0.93, bottom=0.16, top=0.86)
        ax_a, ax_b, ax_c = (fig.add_subplot(g) for g in gs)
        panel_schematic(ax_a, n_motifs=len(data.targets))
        panel_eigenvalues(ax_b, data)
        panel_readout(ax_c, data)
        for ax, letter in zip((ax_a, ax_b, ax_c), "ABC"):
            style.panel_label(ax, letter, x=-0.05 if ax is ax_a else -0.2, y=1.08)
    return fig


def numbers(data: Fig1Data) -> list[Number]:
    """Headline numbers: placement and frequency error per motif, and the stability margin.

    The paper states none for Figure 1, so every ``paper_id`` is ``None``.

    Examples
    --------
    >>> [n.id for n in numbers(prepare(use_cache=False))][:2]
    ['fig1_placement_error_motif1', 'fig1_frequency_error_motif1']
    """
    c = data.config
    out = []
    for k, f in enumerate(c.freqs_hz):
        out.append(Number(
            f"fig1_placement_error_motif{k + 1}", NAME,
            f"motif {k + 1} ({f:g} Hz): max |lambda - target| over the placed pair",
            float(data.placement_error[k]), "|dlambda|",
            note=f"N={c.n}, gain={c.gain}, seed={c.seed}"))
        out.append(Number(
            f"fig1_frequency_error_motif{k + 1}", NAME,
            f"motif {k + 1} ({f:g} Hz): interpolated FFT peak minus target",
            float(data.peak_freq[k] - f), "Hz",
            note=f"largest bin {data.fft_freq[k]:g} Hz, bin {data.fft_bin:g} Hz, "
                 f"{c.duration - c.transient:g} s after a {c.transient:g} s transient"))
    out.append(Number(
        "fig1_max_real_rest", NAME,
        "largest Re(lambda) among the non-placed eigenvalues, over the four motifs (< 1: they decay)",
        float(data.max_real_rest.max()), "Re lambda"))
    return out
