"""The controllers' own-state estimation from PMUs (area_controller.dse): cost, accuracy, closed loop.

    python benchmarks/state_estimation.py cost        # update cost per reporting instant, largest area
    python benchmarks/state_estimation.py accuracy    # RMS errors per area at 0 / 0.2 / 1 % TVE
    python benchmarks/state_estimation.py closed-loop [--scenarios fault-bus1,...]   # J_omega vs ideal
    python benchmarks/state_estimation.py figure --out DIR   # estimated vs true, one unit per area
    python benchmarks/state_estimation.py g9          # G9 against the other units, shipped PSS and data16m's

``cost``: the estimator of paper70's largest area (A2, 9 units) fed the frames of an open-loop
fault-bus1 run at 60 frames/s with 1 % TVE; wall time of each ``AreaDSE.step`` (median, p99), and
for one generator the same filter against filterpy's UKF (per instant). ``accuracy``: coord2 with
PMU-only controllers, fault-bus1, 20 s, errors from 0.2 s after the clearing (angles relative to
the area's centre of inertia; as summary.json reports them), both input forms of the machine
filter at 1 %. ``closed-loop``: every scheme, J_omega improvement over the PSSs alone with PMU-only
controllers as a share of the same scheme's improvement with the exact state. ``g9``: open loop
(PSSs only), fault-bus1, 5 s, A2's estimator alone: RMS errors of G9 and of G1-G8 from 0.35 s on,
on the shipped case (G9's residue-tuned PSS) and with data16m's own PSS on G9 (K = 100), with
each sigma point's own field voltage ("point") and the mean's ("mean"), at 0 / 0.2 / 1 % TVE.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from area_controller.areas import load_areas  # noqa: E402
from area_controller.build import area_tcscs, build_controllers  # noqa: E402
from area_controller.dse import AreaDSE, DSESettings, UnitModel, take  # noqa: E402
from gridmpc.driver import ControllerPort, PlantDriver  # noqa: E402
from gridmpc.runner import run_closed_loop  # noqa: E402
from plant.case import load_case  # noqa: E402
from plant.scenario import load_scenario  # noqa: E402
from plant.system import PowerSystem  # noqa: E402

SCHEMES = ("central", "implicit", "coord1", "coord2")
NOISE = (0.0, 0.002, 0.01)


def frames_of(ps, area_name: str, T: float, noise: float, truth: bool = False):
    """One area's unit frames (t, V, S, f) of an open-loop fault-bus1 run at 60 frames/s; with
    ``truth`` each also carries the plant's machine angles and speeds (2 x units) at that instant."""
    areas = load_areas("paper70-2areas", ps)
    specs = [ControllerPort(name=a.name, input_index=np.array([ps.input_index[n] for n in a.inputs]), input_names=a.inputs,
                      state_cols=np.zeros(0, int), state_names=[],
                      gen_index=np.array([ps.gen_idx[g] for g in a.generators]), pmus=list(a.pmus), u_max=0.1)
             for a in areas.areas]
    d = PlantDriver(ps, load_scenario("fault-bus1"), specs, pmu_noise=noise)
    a = areas[area_name]
    gi = np.array([ps.gen_idx[g] for g in a.generators])
    out = []
    for k in range(int(round(T * 60)) + 1):
        t = k / 60
        d.advance(t)
        fr = d.readings_at(t)
        V = np.array([fr[f"G{g}"].vm * np.exp(1j * fr[f"G{g}"].va) for g in a.generators])
        S = np.array([complex(fr[f"G{g}"].gen_p, fr[f"G{g}"].gen_q) for g in a.generators])
        fq = np.array([fr[f"G{g}"].freq for g in a.generators])
        out.append((t, V, S, fq) + ((ps.view(d.sim.x, "mac")[:2, gi].copy(),) if truth else ()))
    return a, out


def cost(ps) -> None:
    a, fr = frames_of(ps, "A2", 10.0, 0.01)
    dse = AreaDSE(ps, a.generators, a.inputs, settings=DSESettings(noise_tve=0.01))
    ok = np.ones(len(a.generators), bool)
    u = np.zeros(len(a.inputs))
    w, c = [], []
    for t, V, S, fq in fr:
        t0, c0 = time.perf_counter(), time.process_time()
        dse.step(t, V, S, ok, fq, u)
        w.append(time.perf_counter() - t0)
        c.append(time.process_time() - c0)
    w, c = np.array(w[1:]) * 1e3, np.array(c[1:]) * 1e3
    print(f"AreaDSE.step, A2 ({len(a.generators)} units), {len(w)} reporting instants at 60 frames/s, 1 % TVE "
          f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores):")
    print(f"  wall: median {np.median(w):.3f} ms, p99 {np.percentile(w, 99):.3f} ms; CPU: median "
          f"{np.median(c):.3f} ms, p99 {np.percentile(c, 99):.3f} ms (a reporting interval is 16.7 ms)")
    # one generator: this filter against filterpy's
    try:
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
    except ImportError:
        print("  filterpy not installed: no comparison")
        return
    gi = np.array([ps.gen_idx[a.generators[0]]])
    p1 = take(ps.mac, gi)
    m13, m1 = UnitModel(p1, ps.sat_on[gi], 13, "current"), UnitModel(p1, ps.sat_on[gi], 1, "current")
    from area_controller.ukf import SRUKF

    Q = np.diag([1e-8, 1e-9, 1e-6, 1e-6, 1e-6, 1e-6]) / 60
    R = np.eye(2) * 1e-4
    x0 = ps.view(ps.x0, "mac")[:, gi[0]].copy()
    P0 = np.eye(6) * 1e-5
    mine = SRUKF(6, 2, 1)
    mine.set(x0[None], np.linalg.cholesky(P0)[None])
    fp = UnscentedKalmanFilter(dim_x=6, dim_z=2, dt=1 / 60,
                               fx=lambda x, dt, W, v, p: m1.propagate(x[None, None], W, v, v, p, p, dt / 2)[0, 0],
                               hx=lambda x, W1: m1.measure(x[None, None], W1)[0, 0],
                               points=MerweScaledSigmaPoints(6, 1.0, 2.0, 0.0))
    fp.x, fp.P, fp.Q, fp.R = x0.copy(), P0.copy(), Q, R
    vex = np.full((2, 1), ps.vex0[gi[0]])
    pm = np.full((2, 1), ps.pm0[gi[0]])
    tm, tf = [], []
    Wp = np.conj(fr[0][2][:1] / fr[0][1][:1])
    for t, V, S, fq in fr[1:300]:
        W1 = np.conj(S[:1] / V[:1])
        W = np.vstack([Wp, 0.5 * (Wp + W1), W1])
        z = np.array([V[0].real, V[0].imag])
        t0 = time.perf_counter()
        mine.predict(lambda X: m13.propagate(X, W, vex, vex, pm, pm, 1 / 120), np.linalg.cholesky(Q)[None])
        mine.correct(mine.innovation(lambda Y: m13.measure(Y, W1), np.linalg.cholesky(R)[None], z[None]), np.array([0]))
        tm.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fp.predict(W=W, v=vex, p=pm)
        fp.sigmas_f = fp.points_fn.sigma_points(fp.x, fp.P)
        fp.update(z, W1=W1)
        tf.append(time.perf_counter() - t0)
        Wp = W1
    print(f"  one generator, machine filter only: this SR-UKF {np.median(tm) * 1e3:.3f} ms, filterpy UKF "
          f"{np.median(tf) * 1e3:.3f} ms per instant (median; filterpy calls the model per sigma point, "
          f"13 times; this filter once for all points and units)")


def _open_loop(ps, T: float, noise: float):
    """A2's unit frames of an open-loop fault-bus1 run and the plant's machine states at each."""
    a, out = frames_of(ps, "A2", T, noise, truth=True)
    return a, np.array([ps.gen_idx[g] for g in a.generators]), out


def g9(ps) -> None:
    from area_controller.areas import inertia
    from plant.case import load_case

    c = load_case("paper70")
    t = c.tables["pss"]
    t[[i for i in range(len(t)) if int(t[i, 1]) == 9][0], 2:] = [100, 10, 0.2, 0.1, 0.2, 0.1, 0.2, -0.05]
    print("A2's estimator, open loop (PSSs only), fault-bus1, 5 s; RMS error from 0.35 s (angle relative "
          "to A2's centre of inertia); G1-G8 together, G9 alone")
    print("| G9's PSS | field voltage of the sigma points | PMU noise | G1-G8 angle | G1-G8 speed | G9 angle | "
          "G9 speed | rejected frames | G9 unobservable instants |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, p in (("shipped (K = 14, lag)", ps), ("data16m's (K = 100, lead-lag)", PowerSystem(c))):
        for noise in NOISE:
            a, gi, fr = _open_loop(p, 5.0, noise)
            M = inertia(p)[gi]
            i9 = a.generators.index(9)
            for field in ("point", "mean"):
                dse = AreaDSE(p, a.generators, a.inputs, settings=DSESettings(noise_tve=noise, field=field))
                ok = np.ones(len(a.generators), bool)
                u = np.zeros(len(a.inputs))
                ea, ew, lost = [], [], 0
                for tk, V, S, fq, x in fr:
                    dse.step(tk, V, S, ok, fq, u)
                    lost += 9 in [int(g[1:]) for g in dse.unobservable()]
                    if tk >= 0.35:
                        rel = lambda d: d - d @ M / M.sum()  # noqa: E731
                        ea.append(rel(dse.ukf.x[:, 0]) - rel(x[0]))
                        ew.append(dse.ukf.x[:, 1] - x[1])
                ea, ew = np.degrees(np.array(ea)), np.array(ew)
                o = [i for i in range(len(a.generators)) if i != i9]
                r = lambda e: np.sqrt(np.mean(e ** 2))  # noqa: E731
                print(f"| {label} | {field} | {100 * noise:g} % | {r(ea[:, o]):.3f}° | {r(ew[:, o]):.1e} pu | "
                      f"{r(ea[:, i9]):.3f}° | {r(ew[:, i9]):.1e} pu | {dse.stats['rejected']} | {lost} |", flush=True)


def accuracy(ps) -> None:
    print("coord2, PMU-only controllers, fault-bus1, 20 s; RMS error from 0.2 s after the clearing "
          "(angle: relative to the area's centre of inertia)")
    print("| PMU noise (RMS TVE) | machine filter input | A1 angle [deg] | A1 speed [pu] | A2 angle [deg] | A2 speed [pu] | J_omega [pu²s] |")
    print("|---|---|---|---|---|---|---|")
    sc = load_scenario("fault-bus1")
    for noise in NOISE:
        for inp in (("current", "voltage") if noise == 0.01 else ("current",)):
            bundles = build_controllers(ps, "coord2", "paper70-2areas", state="pmu", pmu_noise=noise)
            for bd in bundles:
                bd.dse = AreaDSE(ps, bd.area.generators, bd.model.input_names, area_tcscs(ps, bd.area),
                                 DSESettings(noise_tve=noise, input=inp))
            r = run_closed_loop(ps, sc, "coord2", 20.0, state="pmu", pmu_noise=noise, bundles=bundles)
            e = r.summary["estimation"]
            print(f"| {100 * noise:g} % | {inp} | {e['A1']['angle_rmse_deg']:.3f} | {e['A1']['speed_rmse_pu']:.2e} | "
                  f"{e['A2']['angle_rmse_deg']:.3f} | {e['A2']['speed_rmse_pu']:.2e} | {r.summary['J_omega']:.4e} |",
                  flush=True)


def closed_loop(ps, scenarios) -> None:
    print("J_omega improvement over the PSSs alone with PMU-only controllers, as a share of the same "
          "scheme's improvement with the exact state (20 s)")
    print("(last column: the exact own state at 1 % TVE, where only the boundary estimator and the tie "
          "readings see the noise)")
    print("| scenario | scheme | J_none | J ideal | " + " | ".join(f"{100 * n:g} % TVE" for n in NOISE)
          + " | ideal state, 1 % TVE |")
    print("|---|---|---|---|" + "---|" * (len(NOISE) + 1))
    for name in scenarios:
        sc = load_scenario(name)
        Jn = run_closed_loop(ps, sc, "none", 20.0).summary["J_omega"]
        for scheme in SCHEMES:
            Ji = run_closed_loop(ps, sc, scheme, 20.0, state="ideal").summary["J_omega"]
            cells = []
            for noise in NOISE:
                Jp = run_closed_loop(ps, sc, scheme, 20.0, state="pmu", pmu_noise=noise).summary["J_omega"]
                cells.append(f"{100 * (Jn - Jp) / (Jn - Ji):.1f} % ({Jp:.3e})")
            Jn1 = run_closed_loop(ps, sc, scheme, 20.0, state="ideal", pmu_noise=NOISE[-1]).summary["J_omega"]
            cells.append(f"{100 * (Jn - Jn1) / (Jn - Ji):.1f} % ({Jn1:.3e})")
            print(f"| {name} | {scheme} | {Jn:.3e} | {Ji:.3e} | " + " | ".join(cells) + " |", flush=True)


def figure(ps, out: Path, noise: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = run_closed_loop(ps, load_scenario("fault-bus1"), "coord2", 20.0, state="pmu", pmu_noise=noise)
    tt = np.array([x[0] for x in r.truth])
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for j, b in enumerate(sorted(r.bundles, key=lambda b: b.name)):
        d = b.dse
        i = 0
        th = np.array([h[0] for h in d.history])
        g = d.gidx[i]
        from area_controller.areas import inertia

        M = inertia(ps)[d.gidx]
        dh = np.array([h[1] for h in d.history])
        dt_ = np.array([x[1][d.gidx] for x in r.truth])
        coi_h = dh @ M / M.sum()
        k = np.searchsorted(tt, th - 1e-6)
        coi_t = dt_[k] @ M / M.sum()
        ax[0, j].plot(tt, np.array([x[2][g] for x in r.truth]), "k-", lw=1.5, label="true")
        ax[0, j].plot(th, [h[2][i] for h in d.history], "r--", lw=1, label="estimated")
        ax[1, j].plot(th, np.degrees(dt_[k, i] - coi_t), "k-", lw=1.5, label="true")
        ax[1, j].plot(th, np.degrees(dh[:, i] - coi_h), "r--", lw=1, label="estimated")
        ax[0, j].set_title(f"{b.name}: G{d.gens[i]} ({100 * noise:g} % TVE)")
        ax[0, j].set_ylabel("speed [pu]")
        ax[1, j].set_ylabel("angle - area COI [deg]")
        ax[1, j].set_xlabel("t [s]")
        for a in ax[:, j]:
            a.grid(alpha=0.3)
            a.legend(loc="upper right")
            a.set_xlim(0, 6)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "estimation.png", dpi=110)
    print(f"wrote {out / 'estimation.png'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("cost", "accuracy", "closed-loop", "figure", "g9"))
    ap.add_argument("--scenarios", default="fault-bus1,fault-bus29,fault-bus36,trip-tie-8-9")
    ap.add_argument("--out", default="out/state_estimation")
    ap.add_argument("--noise", type=float, default=0.01, help="figure: PMU noise (RMS TVE)")
    a = ap.parse_args()
    ps = PowerSystem(load_case("paper70"))
    if a.what == "cost":
        cost(ps)
    elif a.what == "accuracy":
        accuracy(ps)
    elif a.what == "g9":
        g9(ps)
    elif a.what == "closed-loop":
        closed_loop(ps, a.scenarios.split(","))
    else:
        figure(ps, Path(a.out), a.noise)
    return 0


if __name__ == "__main__":
    sys.exit(main())
