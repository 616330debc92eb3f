"""Mode meter: electromechanical modes (frequency, damping, amplitude, mode shape) from measured
signals, as a WAMS oscillation monitor estimates them.

Two estimators, both on several channels at once (tie-line flows, angle differences, bus
frequencies: any signals sampled together), over a window of samples:

* :func:`ringdown` -- after a disturbance: multi-channel matrix pencil (Hua & Sarkar 1990; the
  channels' Hankel matrices stacked, one set of poles for all of them), with the model order chosen
  from the singular values against the noise floor, residues by least squares per channel.
* :func:`ambient` -- in normal operation: the same pencil on the channels' auto- and cross-correlation
  functions against a reference channel (for a linear system driven by white noise they are sums of
  damped sinusoids with the system's poles).

:func:`sliding` runs either over successive windows. Signals are resampled to ``fs`` (default 10 Hz,
after a zero-phase low-pass at 0.4 fs) and each channel is scaled by its RMS, so channels of
different units weigh alike; amplitudes and shapes are reported in the channel's own units.

Conventions: lambda = sigma + j omega [1/s]; frequency omega / 2 pi [Hz]; damping ratio
zeta = -sigma / |lambda| (positive = decaying); amplitude of a mode on a channel = peak value of its
oscillation at the window start (2 |residue|); mode shape = complex residues over the channels,
the largest = 1 (the phase says which channels swing against which).

Validity in [0, 1] of each mode: the product of (a) consistency -- the same pole found again by a
second pencil of a different size (1 when within 1 % of |lambda|, falling to 0 at 10 %), (b) the
signal-to-noise ratio of the mode against the fit's residual (ambient: or against the correlation
estimate's standard error, when larger; 0 at 0 dB, 1 at 20 dB and above) and
(c) cycles -- at least two periods in the window and an envelope that lasts at least one period.
A mode with validity below 0.5 should not be reported as a measurement.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

try:     # the pencils' matrices are small: a multi-threaded BLAS on busy cores costs 5-50x more
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover - optional
    threadpool_limits = None


def _one_thread(fn):
    """Run fn with the BLAS/LAPACK thread pools held to one thread (when threadpoolctl is there)."""
    if threadpool_limits is None:  # pragma: no cover
        return fn

    @functools.wraps(fn)
    def wrapper(*a, **kw):
        with threadpool_limits(limits=1):
            return fn(*a, **kw)
    return wrapper

__all__ = ["Mode", "ModeEstimate", "ringdown", "ambient", "sliding", "resample", "matrix_pencil",
           "VALID"]

VALID = 0.5          # validity at and above which a mode counts as measured
AMBIENT_SPAN = 40    # an ambient window holds at least this many correlation lengths (lags_s)


@dataclass(frozen=True)
class Mode:
    """One oscillatory mode found in a window."""

    lam: complex                 #: continuous-time eigenvalue [1/s]
    amplitude: np.ndarray        #: per channel: peak oscillation at the window start [channel units]
    shape: np.ndarray            #: per channel: complex residue, the largest = 1
    energy: float                #: share of the window's fitted signal energy (scaled channels)
    snr_db: float                #: mode RMS over residual RMS [dB]
    consistency: float           #: |lambda - lambda'| / |lambda| against a second pencil
    validity: float              #: 0..1, see the module docstring

    @property
    def freq_hz(self) -> float:
        return abs(self.lam.imag) / (2 * math.pi)

    @property
    def damping(self) -> float:
        return -self.lam.real / abs(self.lam) if self.lam != 0 else 1.0


@dataclass
class ModeEstimate:
    """The modes of one window [t_start, t_end] on ``channels``."""

    t_start: float
    t_end: float
    channels: list[str]
    method: str                                   #: "ringdown" or "ambient"
    modes: list[Mode] = field(default_factory=list)   #: in the band, largest energy first
    order: int = 0                                #: model order chosen (poles, both signs)
    fit: float = float("nan")                     #: 1 - residual energy / signal energy
    note: str = ""                                #: why there is nothing, when there is nothing

    def dominant(self, channel: int | str = None, fmin: float = 0.0, fmax: float = math.inf,
                 valid: float = 0.0) -> Mode | None:
        """Mode of largest amplitude on ``channel`` (largest energy overall if None) in [fmin, fmax] Hz
        with validity >= ``valid``; None if there is none."""
        cand = [m for m in self.modes if fmin <= m.freq_hz <= fmax and m.validity >= valid]
        if not cand:
            return None
        if channel is None:
            return max(cand, key=lambda m: m.energy)
        c = self.channels.index(channel) if isinstance(channel, str) else int(channel)
        return max(cand, key=lambda m: m.amplitude[c])


# ------------------------------------------------------------------------------------------ core


def resample(t: np.ndarray, Y: np.ndarray, fs: float, t_start: float | None = None,
             t_end: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Y (samples x channels) at times t onto a uniform grid at fs [Hz] over [t_start, t_end],
    after a zero-phase 4th-order Butterworth low-pass at 0.4 fs (applied on a uniform grid at the
    data's own rate when it is faster than fs)."""
    from scipy.signal import butter, sosfiltfilt

    t = np.asarray(t, float)
    Y = np.asarray(Y, float).reshape(t.size, -1)
    lo = t[0] if t_start is None else max(t_start, t[0])
    hi = t[-1] if t_end is None else min(t_end, t[-1])
    if hi - lo < 2.0 / fs:
        return np.zeros(0), np.zeros((0, Y.shape[1]))
    dt_data = float(np.median(np.diff(t))) if t.size > 1 else 1.0 / fs
    fs_data = min(1.0 / max(dt_data, 1e-6), 20 * fs)
    if fs_data > 1.25 * fs:
        # filter on a uniform grid at (about) the data's rate over a margin around the window; the
        # grid runs from exactly a to exactly b, so the window's ends are inside it (an arange can
        # drop its last point to rounding, and the interpolation then held the last value flat)
        pad = 10.0 / fs
        a, b = max(t[0], lo - pad), min(t[-1], hi + pad)
        n = max(1, int(round((b - a) * fs_data)))
        tu = np.linspace(a, b, n + 1)
        Yu = np.column_stack([np.interp(tu, t, Y[:, c]) for c in range(Y.shape[1])])
        if tu.size > 30:      # odd extension over the filter's settling time (10 / fs) at the ends
            sos = butter(4, 0.4 * fs, fs=n / (b - a), output="sos")
            Yu = sosfiltfilt(sos, Yu, axis=0, padlen=min(int(pad * n / (b - a)), tu.size - 1))
        t, Y = tu, Yu
    tt = np.arange(lo, hi + 0.5 / fs, 1.0 / fs)
    tt = tt[tt <= hi + 1e-9]
    return tt, np.column_stack([np.interp(tt, t, Y[:, c]) for c in range(Y.shape[1])])


def _hankel_stack(Y: np.ndarray, L: int) -> np.ndarray:
    """Rows [y_c[i], ..., y_c[i+L]] for i = 0..N-L-1, stacked over the channels c."""
    N, m = Y.shape
    idx = np.arange(N - L)[:, None] + np.arange(L + 1)[None, :]
    return Y[idx].transpose(2, 0, 1).reshape(m * (N - L), L + 1)


def _order(s: np.ndarray, max_order: int, tol: float) -> int:
    """Model order from the singular values s (descending): the values above both tol * s[0] and
    three times the noise floor (median of the smaller half); at most max_order."""
    floor = float(np.median(s[s.size // 2:])) if s.size > 3 else 0.0
    keep = (s > tol * s[0]) & (s > 3.0 * floor)
    return int(min(max_order, max(1, np.sum(keep))))


def _pencil(Y: np.ndarray, dt: float, order: int | None = None, L: int | None = None,
            max_order: int = 40, tol: float = 1e-4):
    """The matrix pencil of :func:`matrix_pencil`: (lam, z, Rs, Z, k0, order), the residues Rs on
    the referred Vandermonde matrix Z (see :func:`_vandermonde`)."""
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    N = Y.shape[0]
    L = int(L or max(2, N // 3))
    L = min(L, N - 2)
    H = _hankel_stack(Y, L)
    _, s, Vh = np.linalg.svd(H, full_matrices=False)
    if s[0] <= 0:
        e = np.zeros(0, complex)
        return e, e, np.zeros((0, Y.shape[1]), complex), np.zeros((N, 0), complex), np.zeros(0, int), 0
    M = int(order) if order is not None else _order(s, max_order, tol)
    M = max(1, min(M, L - 1, s.size))
    V = Vh[:M].conj().T
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:]).astype(complex)
    z = z[np.abs(z) > 1e-8]
    Rs, Z, k0 = _fit_residues(z, Y)
    return np.log(z) / dt, z, Rs, Z, k0, M


def matrix_pencil(Y: np.ndarray, dt: float, order: int | None = None, L: int | None = None,
                  max_order: int = 40, tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray, int]:
    """Multi-channel matrix pencil: Y[k, c] ~ sum_i R[i, c] z_i^k.

    Returns (lam = ln(z)/dt [1/s], residues R (modes x channels, complex) at k = 0, order). ``L``:
    pencil parameter (default N/3); ``order``: number of poles (default from the singular values)."""
    lam, z, Rs, _Z, k0, M = _pencil(Y, dt, order, L, max_order, tol)
    return lam, _at_start(Rs, z, k0), M


def _vandermonde(z: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(Z, k0): Z[k, i] = z_i^(k - k0_i), k = 0..N-1, with k0_i = N - 1 for a growing pole
    (|z_i| > 1) and 0 otherwise. Every entry is at most 1 in magnitude: a growing pole's powers are
    referred to the window's end, so they never overflow (a spurious fast-growing pole, |z|^N above
    1e154, overflowed the columns' norms)."""
    logz = np.log(np.asarray(z, complex))
    k0 = np.where(logz.real > 0, N - 1, 0)
    return np.exp((np.arange(N)[:, None] - k0[None, :]) * logz[None, :]), k0


def _fit_residues(z: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Rs, Z, k0): residues Rs (poles x channels) of Y[k, c] ~ sum_i Rs[i, c] Z[k, i] on the
    referred Vandermonde matrix Z of :func:`_vandermonde`, by least squares with its columns scaled
    to unit norm (a fast-growing pole cannot swamp the others)."""
    Z, k0 = _vandermonde(z, Y.shape[0])
    cn = np.linalg.norm(Z, axis=0)
    cn[~(cn > 0)] = np.inf
    return np.linalg.lstsq(Z / cn, Y.astype(complex), rcond=None)[0] / cn[:, None], Z, k0


def _at_start(Rs: np.ndarray, z: np.ndarray, k0: np.ndarray) -> np.ndarray:
    """Residues at the window's start, R = Rs z^-k0 (a pole growing out of nothing: ~0)."""
    return Rs * np.exp(-k0 * np.log(np.asarray(z, complex)))[:, None]


def _residues(z: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Residues R (poles x channels) of Y[k, c] ~ sum_i R[i, c] z_i^k (k = 0 at the window start)."""
    Rs, _Z, k0 = _fit_residues(z, Y)
    return _at_start(Rs, z, k0)


def _consistency(lam: complex, other: np.ndarray) -> float:
    if other.size == 0:
        return math.inf
    return float(np.min(np.abs(other - lam)) / max(abs(lam), 1e-12))


def _modes(fit_: tuple, lam2: np.ndarray, scale: np.ndarray, Ys: np.ndarray,
           fmin: float, fmax: float, T: float, live: np.ndarray | None = None,
           floor: float = 0.0) -> tuple[list[Mode], float]:
    """Modes in the band from a pencil's result ``fit_`` (of :func:`_pencil`, on the scaled channels
    Ys; ``scale``: the channels' RMS; ``live``: which of all channels those are). The noise of the
    signal-to-noise ratio is the fit's residual RMS, or ``floor`` when that is larger (the
    standard error of an estimated correlation function, which a fit of high order can follow)."""
    lam, z, Rs, Z, k0, _M = fit_
    R0 = _at_start(Rs, z, k0)
    N = Ys.shape[0]
    fitted = (Z @ Rs).real
    resid = Ys - fitted
    e_sig = float(np.sum(Ys ** 2))
    fit = 1.0 - float(np.sum(resid ** 2)) / e_sig if e_sig > 0 else float("nan")
    noise_rms = max(math.sqrt(max(float(np.mean(resid ** 2)), 1e-30)), floor)
    out = []
    for i, l in enumerate(lam):
        f = l.imag / (2 * math.pi)
        if not (fmin <= f <= fmax):
            continue
        e_i = float(np.sum(np.abs(2 * Z[:, i][:, None] * Rs[i][None, :]) ** 2)) / 2.0
        rms_i = math.sqrt(e_i / (N * Ys.shape[1]))
        snr = 20 * math.log10(max(rms_i, 1e-30) / noise_rms)
        cons = _consistency(l, lam2)
        amp = 2 * np.abs(R0[i]) * scale
        if live is not None:
            amp = np.zeros(live.size)
            amp[live] = 2 * np.abs(R0[i]) * scale
        ref = int(np.argmax(np.abs(Rs[i]) * scale))
        shape = (Rs[i] * scale) / (Rs[i][ref] * scale[ref]) if abs(Rs[i][ref]) > 0 else Rs[i] * 0
        # how long the envelope lasts: time to fall by e^-2 (inf if growing)
        t_env = 2.0 / -l.real if l.real < 0 else math.inf
        cyc = min(1.0, f * T / 2.0, f * t_env)
        v_cons = float(np.clip((0.10 - cons) / 0.09, 0.0, 1.0))
        v_snr = float(np.clip(snr / 20.0, 0.0, 1.0))
        out.append(Mode(lam=complex(l), amplitude=np.asarray(amp, float), shape=shape, energy=e_i / e_sig if e_sig else 0.0,
                        snr_db=snr, consistency=cons, validity=v_cons * v_snr * cyc))
    out.sort(key=lambda m: -m.energy)
    return out, fit


def _prepare(t, Y, channels):
    t = np.asarray(t, float)
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    if Y.shape[0] != t.size:
        raise ValueError(f"{Y.shape[0]} samples for {t.size} times")
    if channels is None:
        channels = [f"ch{i}" for i in range(Y.shape[1])]
    if len(channels) != Y.shape[1]:
        raise ValueError(f"{len(channels)} channel names for {Y.shape[1]} channels")
    ok = np.isfinite(Y).all(axis=1) & np.isfinite(t)
    return t[ok], Y[ok], list(channels)


def _window(method: str, t, Y, channels, t_start, t_end, fs: float):
    """The common start of both estimators: the finite samples, the estimate to fill in (its note
    set when there are too few samples), the window resampled at fs (None when too few) and each
    channel's largest magnitude over the whole record."""
    t, Y, channels = _prepare(t, Y, channels)
    est = ModeEstimate(t_start=float(t_start if t_start is not None else (t[0] if t.size else 0.0)),
                       t_end=float(t_end if t_end is not None else (t[-1] if t.size else 0.0)),
                       channels=channels, method=method)
    if t.size < 4:
        est.note = "too few samples"
        return est, None, None, None
    tt, Yr = resample(t, Y, fs, t_start, t_end)
    return est, tt, Yr, np.max(np.abs(Y), axis=0)


def _fit(est: ModeEstimate, data: np.ndarray, dt: float, live: np.ndarray, scale: np.ndarray,
         order: int | None, max_order: int, fmin: float, fmax: float, T: float,
         floor: float = 0.0) -> ModeEstimate:
    """The matrix pencil on ``data`` (samples x live channels, scaled by ``scale``) and a second one
    of the same order with a longer pencil parameter (each pole's consistency); the modes in
    [fmin, fmax] Hz over every channel of ``est`` (0 for the ones left out). An ill-posed window
    gives no estimate and a note, never an error. ``floor``: the noise floor of the SNR (0: the fit's
    residual alone)."""
    try:
        fit_ = _pencil(data, dt, order=order, max_order=max_order)
        M = fit_[-1]
        lam2 = _pencil(data, dt, order=M, L=max(M + 2, int(data.shape[0] * 0.45)))[0]
    except np.linalg.LinAlgError as e:
        est.note = f"no fit: {e}"
        return est
    modes, fit = _modes(fit_, lam2, scale[live], data, fmin, fmax, T, live,
                        floor=floor)
    est.modes = [_widen(m, live) for m in modes]
    est.order, est.fit = M, fit
    if not est.modes:
        est.note = f"no oscillatory mode in {fmin:g}-{fmax:g} Hz"
    return est


@_one_thread
def ringdown(t, Y, channels=None, t_start: float | None = None, t_end: float | None = None, fs: float = 10.0,
             fmin: float = 0.1, fmax: float = 2.0, order: int | None = None, max_order: int = 40,
             detrend: str = "mean", weights=None) -> ModeEstimate:
    """Modes of a ringdown: Y (samples x channels) at times t [s], window [t_start, t_end].

    ``detrend``: "mean" (remove each channel's mean; the slow recovery is fitted by real poles) or
    "last" (remove the final value). ``weights``: per channel, what its RMS-scaled signal weighs in
    the fit (default 1 each; e.g. 1/sqrt(n) for each of a group of n channels that should weigh as
    one). Channels that do not move (RMS below 1e-9 of their level or 1e-12) are left out of the
    fit and get amplitude 0."""
    est, tt, Yr, level = _window("ringdown", t, Y, channels, t_start, t_end, fs)
    if tt is None:
        return est
    if tt.size < 20:
        est.note = f"window too short ({tt.size} samples at {fs:g} Hz)"
        return est
    est.t_start, est.t_end = float(tt[0]), float(tt[-1])
    Yr = Yr - (Yr.mean(axis=0) if detrend == "mean" else Yr[-1])
    rms = np.sqrt(np.mean(Yr ** 2, axis=0))
    live = rms > np.maximum(1e-9 * level, 1e-12)
    if not live.any():
        est.note = "no channel moves"
        return est
    n_ch = Yr.shape[1]
    w = np.ones(n_ch) if weights is None else np.asarray(weights, float)
    if w.shape != (n_ch,) or not np.all(np.isfinite(w) & (w > 0)):
        raise ValueError(f"weights must be {n_ch} positive numbers")
    scale = np.where(live, rms, 1.0) / w      # amplitudes and shapes come back in channel units
    return _fit(est, Yr[:, live] / scale[live], 1.0 / fs, live, scale, order, max_order, fmin, fmax,
                tt[-1] - tt[0])


def _widen(m: Mode, live: np.ndarray) -> Mode:
    if live.all():
        return m
    sh = np.zeros(live.size, complex)
    sh[live] = m.shape
    return Mode(lam=m.lam, amplitude=m.amplitude, shape=sh, energy=m.energy, snr_db=m.snr_db,
                consistency=m.consistency, validity=m.validity)


@_one_thread
def ambient(t, Y, channels=None, t_start: float | None = None, t_end: float | None = None, fs: float = 10.0,
            fmin: float = 0.1, fmax: float = 2.0, lags_s: float = 5.0, ref: int | None = None,
            order: int | None = None, max_order: int = 30) -> ModeEstimate:
    """Modes of ambient data (the response to small random load changes): the matrix pencil on the
    correlation functions R_c(tau) = E[y_c(t + tau) y_ref(t)], tau = 0..lags_s, of each channel with
    the reference channel ``ref`` (default the first; every channel is scaled to unit RMS first).
    The window must span ``AMBIENT_SPAN`` x lags_s (200 s by default). Amplitudes are those of the correlation functions' modes
    (channel units x reference RMS); the shapes are the modes' shapes. Needs a window of many
    periods of the slowest mode (minutes in practice)."""
    est, tt, Yr, _ = _window("ambient", t, Y, channels, t_start, t_end, fs)
    if tt is None:
        return est
    K = int(round(lags_s * fs))
    if tt.size < AMBIENT_SPAN * K:
        est.note = f"window too short for {lags_s:g} s of lags (needs {AMBIENT_SPAN * lags_s:g} s)"
        return est
    est.t_start, est.t_end = float(tt[0]), float(tt[-1])
    Yr = Yr - Yr.mean(axis=0)
    rms = np.sqrt(np.mean(Yr ** 2, axis=0))
    live = rms > 1e-12
    if not live.any():
        est.note = "no channel moves"
        return est
    scale = np.where(live, rms, 1.0)
    Ys = Yr[:, live] / scale[live]
    r = 0 if ref is None else int(np.flatnonzero(live).tolist().index(ref))
    n = Ys.shape[0]
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    F = np.fft.rfft(Ys, nfft, axis=0)
    C = np.fft.irfft(F * np.conj(F[:, r])[:, None], nfft, axis=0)[:K + 1] / (n - np.arange(K + 1))[:, None]
    # Bartlett: the standard error of an estimated correlation (unit-RMS channels, n samples) is
    # sqrt((1 + 2 sum_k rho_k^2) / n), rho the reference's normalized autocorrelation
    rho = C[1:, r] / C[0, r] if C[0, r] > 0 else np.zeros(K)
    floor = math.sqrt((1.0 + 2.0 * float(np.sum(rho ** 2))) / n)
    return _fit(est, C, 1.0 / fs, live, scale, order, max_order, fmin, fmax, lags_s, floor=floor)


def sliding(t, Y, channels=None, window: float = 10.0, step: float = 5.0, method: str = "ringdown",
            t_start: float | None = None, t_end: float | None = None, **kw) -> list[ModeEstimate]:
    """``ringdown`` or ``ambient`` over the windows [a, a + window], a = t_start, t_start + step, ...
    (the last window ends at t_end or the last sample)."""
    if method not in ("ringdown", "ambient"):
        raise ValueError(f"method must be 'ringdown' or 'ambient', got {method!r}")
    if not (window > 0 and step > 0):
        raise ValueError("window and step must be positive")
    t = np.asarray(t, float)
    if t.size == 0:
        return []
    lo = t[0] if t_start is None else t_start
    hi = t[-1] if t_end is None else min(t_end, t[-1])
    fn = ringdown if method == "ringdown" else ambient
    slack = float(np.median(np.diff(t))) if t.size > 1 else 0.0    # a window may miss its last sample
    out = []
    a = lo
    while a + window <= hi + slack + 1e-9:
        out.append(fn(t, Y, channels, t_start=a, t_end=a + window, **kw))
        a += step
    return out
