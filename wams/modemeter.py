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
signal-to-noise ratio of the mode against the fit's residual (0 at 0 dB, 1 at 20 dB and above) and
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
        # filter on a uniform grid at the data's rate over a margin around the window
        pad = 3.0 / fs
        a, b = max(t[0], lo - pad), min(t[-1], hi + pad)
        tu = np.arange(a, b + 0.5 / fs_data, 1.0 / fs_data)
        tu = tu[tu <= t[-1]]
        Yu = np.column_stack([np.interp(tu, t, Y[:, c]) for c in range(Y.shape[1])])
        if tu.size > 30:
            sos = butter(4, 0.4 * fs, fs=fs_data, output="sos")
            Yu = sosfiltfilt(sos, Yu, axis=0, padlen=min(3 * 9, tu.size - 1))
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


def matrix_pencil(Y: np.ndarray, dt: float, order: int | None = None, L: int | None = None,
                  max_order: int = 40, tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray, int]:
    """Multi-channel matrix pencil: Y[k, c] ~ sum_i R[i, c] z_i^k.

    Returns (lam = ln(z)/dt [1/s], residues R (modes x channels, complex), order). ``L``: pencil
    parameter (default N/3); ``order``: number of poles (default from the singular values)."""
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    N = Y.shape[0]
    L = int(L or max(2, N // 3))
    L = min(L, N - 2)
    H = _hankel_stack(Y, L)
    _, s, Vh = np.linalg.svd(H, full_matrices=False)
    if s[0] <= 0:
        return np.zeros(0, complex), np.zeros((0, Y.shape[1]), complex), 0
    M = int(order) if order is not None else _order(s, max_order, tol)
    M = max(1, min(M, L - 1, s.size))
    V = Vh[:M].conj().T
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:]).astype(complex)
    z = z[np.abs(z) > 1e-8]
    return np.log(z) / dt, _residues(z, Y), M


def _residues(z: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Residues R (poles x channels) of Y[k, c] ~ sum_i R[i, c] z_i^k by least squares on the
    Vandermonde matrix with its columns scaled to unit norm, so that a spurious fast-growing pole
    cannot swamp the others; a pole whose powers overflow over the window gets a zero residue."""
    N = Y.shape[0]
    with np.errstate(over="ignore", invalid="ignore"):
        Z = np.power.outer(z, np.arange(N)).T        # N x M
    bad = ~np.isfinite(Z).all(axis=0)
    Z[:, bad] = 0.0
    cn = np.linalg.norm(Z, axis=0)
    cn[bad | (cn == 0)] = np.inf
    return np.linalg.lstsq(Z / cn, Y.astype(complex), rcond=None)[0] / cn[:, None]


def _consistency(lam: complex, other: np.ndarray) -> float:
    if other.size == 0:
        return math.inf
    return float(np.min(np.abs(other - lam)) / max(abs(lam), 1e-12))


def _modes(lam: np.ndarray, R: np.ndarray, lam2: np.ndarray, scale: np.ndarray, Ys: np.ndarray, dt: float,
           fmin: float, fmax: float, T: float, amplitude_of=None) -> tuple[list[Mode], float]:
    """Modes in the band from a pencil's poles and residues (on the scaled channels Ys)."""
    N = Ys.shape[0]
    with np.errstate(over="ignore", invalid="ignore"):
        Z = np.power.outer(np.exp(lam * dt), np.arange(N)).T
        Z[~np.isfinite(Z)] = 0.0      # a pole that overflows has a zero residue (see matrix_pencil)
    fitted = (Z @ R).real
    resid = Ys - fitted
    e_sig = float(np.sum(Ys ** 2))
    fit = 1.0 - float(np.sum(resid ** 2)) / e_sig if e_sig > 0 else float("nan")
    noise_rms = math.sqrt(max(float(np.mean(resid ** 2)), 1e-30))
    out = []
    for i, l in enumerate(lam):
        f = l.imag / (2 * math.pi)
        if not (fmin <= f <= fmax):
            continue
        zi = Z[:, i]
        e_i = float(np.sum(np.abs(2 * zi[:, None] * R[i][None, :]).real ** 2)) / 2.0
        rms_i = math.sqrt(e_i / (N * Ys.shape[1]))
        snr = 20 * math.log10(max(rms_i, 1e-30) / noise_rms)
        cons = _consistency(l, lam2)
        amp = 2 * np.abs(R[i]) * scale if amplitude_of is None else amplitude_of(i)
        ref = int(np.argmax(np.abs(R[i]) * scale))
        shape = (R[i] * scale) / (R[i][ref] * scale[ref]) if abs(R[i][ref]) > 0 else R[i] * 0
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


@_one_thread
def ringdown(t, Y, channels=None, t_start: float | None = None, t_end: float | None = None, fs: float = 10.0,
             fmin: float = 0.1, fmax: float = 2.0, order: int | None = None, max_order: int = 40,
             detrend: str = "mean") -> ModeEstimate:
    """Modes of a ringdown: Y (samples x channels) at times t [s], window [t_start, t_end].

    ``detrend``: "mean" (remove each channel's mean; the slow recovery is fitted by real poles) or
    "last" (remove the final value). Channels that do not move (RMS below 1e-9 of their level or
    1e-12) are left out of the fit and get amplitude 0."""
    t, Y, channels = _prepare(t, Y, channels)
    est = ModeEstimate(t_start=float(t_start if t_start is not None else (t[0] if t.size else 0.0)),
                       t_end=float(t_end if t_end is not None else (t[-1] if t.size else 0.0)),
                       channels=channels, method="ringdown")
    if t.size < 4:
        est.note = "too few samples"
        return est
    tt, Yr = resample(t, Y, fs, t_start, t_end)
    if tt.size < 20:
        est.note = f"window too short ({tt.size} samples at {fs:g} Hz)"
        return est
    est.t_start, est.t_end = float(tt[0]), float(tt[-1])
    Yr = Yr - (Yr.mean(axis=0) if detrend == "mean" else Yr[-1])
    rms = np.sqrt(np.mean(Yr ** 2, axis=0))
    level = np.max(np.abs(Y), axis=0)
    live = rms > np.maximum(1e-9 * level, 1e-12)
    if not live.any():
        est.note = "no channel moves"
        return est
    scale = np.where(live, rms, 1.0)
    Ys = Yr[:, live] / scale[live]
    dt = 1.0 / fs
    N = Ys.shape[0]
    try:
        lam, R, M = matrix_pencil(Ys, dt, order=order, max_order=max_order)
        lam2, _, _ = matrix_pencil(Ys, dt, order=M, L=max(M + 2, int(N * 0.45)))
    except np.linalg.LinAlgError as e:      # an ill-posed window gives no estimate, never an error
        est.note = f"no fit: {e}"
        return est
    T = tt[-1] - tt[0]
    full = np.zeros(len(channels))

    def amp(i):
        a = full.copy()
        a[live] = 2 * np.abs(R[i]) * scale[live]
        return a
    modes, fit = _modes(lam, R, lam2, scale[live], Ys, dt, fmin, fmax, T, amplitude_of=amp)
    # shapes over every channel (0 for the ones left out)
    est.modes = [_widen(m, live) for m in modes]
    est.order, est.fit = M, fit
    if not est.modes:
        est.note = f"no oscillatory mode in {fmin:g}-{fmax:g} Hz"
    return est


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
    t, Y, channels = _prepare(t, Y, channels)
    est = ModeEstimate(t_start=float(t_start if t_start is not None else (t[0] if t.size else 0.0)),
                       t_end=float(t_end if t_end is not None else (t[-1] if t.size else 0.0)),
                       channels=channels, method="ambient")
    if t.size < 4:
        est.note = "too few samples"
        return est
    tt, Yr = resample(t, Y, fs, t_start, t_end)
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
    dt = 1.0 / fs
    lam, R, M = matrix_pencil(C, dt, order=order, max_order=max_order)
    lam2, _, _ = matrix_pencil(C, dt, order=M, L=max(M + 2, int((K + 1) * 0.45)))
    full = np.zeros(len(channels))

    def amp(i):
        a = full.copy()
        a[live] = 2 * np.abs(R[i]) * scale[live]
        return a
    modes, fit = _modes(lam, R, lam2, scale[live], C, dt, fmin, fmax, lags_s, amplitude_of=amp)
    est.modes = [_widen(m, live) for m in modes]
    est.order, est.fit = M, fit
    if not est.modes:
        est.note = f"no oscillatory mode in {fmin:g}-{fmax:g} Hz"
    return est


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
