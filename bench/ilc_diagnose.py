"""Why the ILC misses its target on a seed: one wind-field circle (100 s laps, clean link), in process, then

- per lap and axis, the max error, the phase where it is, and the field's stiffness there (the largest real
  eigenvalue of the field's gradient on the path, against the position loop's own, 1 / its compliance);
- how much the loop with the field's gradient along the path amplifies a position error over 15 s (its
  linearised transition, no learning: what any feedforward leaves to the onboard's feedback), cyclic saturation,
  the repeat test's rho and events (is rct-da's part flown at all);
- a figure: the error per lap along the path, the compensation flown per lap against the one the true force
  needs, the force; and the error's spectrum per lap against the Q-filter's band.

    .venv/bin/python bench/ilc_diagnose.py --seed 3 --out docs/results [--set ilc.gain=0.6]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "bench"))

from bench_ilc import LAPS, PERIOD, needed  # noqa: E402


def field_and_loop(seed: int):
    from services.api import build_options
    from services.ground.loop_model import LoopModel
    from services.ground.trajectory import Circle
    from services.plant.wind import WindField, WindFieldConfig

    opts = build_options("circle", controller="pd", set={"circle.period": PERIOD})
    return WindField(WindFieldConfig(), seed), Circle(period=PERIOD), LoopModel(opts.make_part("onboard").design,
                                                                                 opts.onboard.kp)


def gradient(field, path, t: float, h: float = 1e-4) -> np.ndarray:
    """The field's gradient (m/s^2 per m, 2 x 2) on the path at t."""
    (x, y, _), _, _ = path.sample(t)
    return np.column_stack([np.subtract(field.at(x + h, y), field.at(x - h, y)),
                            np.subtract(field.at(x, y + h), field.at(x, y - h))]) / (2 * h)


def amplification(field, path, loop, window: float = 15.0) -> tuple[float, float]:
    """(largest position-to-position gain of the loop linearised with the field's gradient along the path over
    `window` s, the phase it starts at)."""
    steps = int(round(PERIOD / loop.dt))
    a = []
    for k in range(steps):
        p = np.zeros_like(loop.Phi)
        p[:, 6:8] = loop._force @ gradient(field, path, k * loop.dt)
        a.append(loop.Phi + p)
    worst = (0.0, 0.0)
    for start in np.arange(0.0, PERIOD, 2.0):
        k0, tr = int(start / loop.dt), np.eye(len(loop.z))
        for i in range(int(window / loop.dt)):
            tr = a[(k0 + i) % steps] @ tr
            worst = max(worst, (float(np.linalg.norm(tr[6:8, 6:8], 2)), float(start)))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--delay", type=float, default=0.0)
    ap.add_argument("--set", action="append", default=[], help="key=json value, e.g. ilc.gain=0.6")
    ap.add_argument("--tag", default="", help="added to the figure's name")
    ap.add_argument("--true-gradient", action="store_true", help="with ilc.gradient: the field's true gradient on "
                    "the path in place of the one estimated from the passes (what the law could do at best)")
    ap.add_argument("--out", default="/tmp")
    a = ap.parse_args(argv)
    import services

    sets = {"circle.period": PERIOD, **{k: json.loads(v) for k, v in (s.split("=", 1) for s in a.set)}}
    if a.true_gradient:
        from services.ground.ilc import ILC

        field, path, _ = field_and_loop(a.seed)

        def true(self, b, fresh, now):
            self.S[b] = gradient(field, path, b * self.phase.bin_s)

        ILC._gradient = true
    f = services.fly("circle", controller="ilc", delay=a.delay, seed=a.seed, duration=PERIOD * LAPS,
                     disturbance_model="wind-field", set=sets)
    s, ilc = f.series, f.summary["rct"]["ilc"]
    t = s["t"].to_numpy()
    e = np.column_stack([(s["x_d"] - s["x"]).to_numpy(), (s["y_d"] - s["y"]).to_numpy()])
    cn = np.column_stack([s["cn_x"].to_numpy(), s["cn_y"].to_numpy()])
    field, path, loop = field_and_loop(a.seed)
    stiff = 1.0 / abs(loop.force_response(1e-4))
    eig = lambda p: float(np.max(np.linalg.eigvals(gradient(field, path, p)).real))  # noqa: E731
    grid = np.arange(0.0, PERIOD, 0.5)
    peaks = np.array([eig(p) for p in grid])
    print(f"seed {a.seed}: the loop's stiffness {stiff:.2f} m/s^2 per m; the field's along the path peaks at "
          f"{peaks.max():.2f} (phase {grid[peaks.argmax()]:g} s), above the loop's for "
          f"{0.5 * np.count_nonzero(peaks > stiff):g} s of the lap")
    gain, start = amplification(field, path, loop)
    print(f"  the linearised loop amplifies a position error up to {gain:.2f} x over 15 s (from phase {start:g} s)")
    sat = (np.abs(s["lat"].to_numpy()) >= 0.0959) | (np.abs(s["lon"].to_numpy()) >= 0.0959)
    print(f"  cyclic at its limit in {np.count_nonzero(sat)} samples; rho {ilc['rho']}, K's share "
          f"{ilc['repeat_weight']}; events {ilc['events']}; margin {ilc['margin']}")
    if "gradient" in ilc["map"]:  # the gradient the ground estimated against the field's on the path
        ph = np.asarray(ilc["map"]["phase_s"])
        est = np.asarray(ilc["map"]["gradient"])
        true = np.array([gradient(field, path, p) for p in ph])
        for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)):
            r = np.corrcoef(est[:, i, j], true[:, i, j])[0, 1]
            print(f"  gradient {'xy'[i]}{'xy'[j]}: estimated rms {np.sqrt(np.mean(est[:, i, j] ** 2)):.2f}, true rms "
                  f"{np.sqrt(np.mean(true[:, i, j] ** 2)):.2f}, correlation {r:.2f}, rms error "
                  f"{np.sqrt(np.mean((est[:, i, j] - true[:, i, j]) ** 2)):.2f} m/s^2 per m")
    lap_of = (t // PERIOD).astype(int)
    for j in range(LAPS):
        m = lap_of == j
        cells = []
        for i, name in enumerate("xy"):
            k = np.argmax(np.abs(e[m, i]))
            ph = t[m][k] - j * PERIOD
            cells.append(f"{name} {abs(e[m, i][k]) * 100:6.2f} cm at {ph:5.1f} s (field {eig(ph):+.2f})")
        print(f"  lap {j + 1}: " + "; ".join(cells))
    figure(a, t, e, cn, lap_of)
    return 0


def figure(a, t, e, cn, lap_of) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from services.ground.ilc_config import q_of

    ph = np.arange(int(PERIOD / 0.1)) * 0.1
    need, force = needed(ph, a.seed)
    fig, ax = plt.subplots(4, 2, figsize=(12, 11))
    for j in range(LAPS):
        m = lap_of == j
        for i in range(2):
            ax[0, i].plot(t[m] - j * PERIOD, e[m, i] * 100, lw=0.8, label=f"lap {j + 1}")
            ax[1, i].plot(t[m] - j * PERIOD, cn[m, i] * 100, lw=0.8)
            spec = np.abs(np.fft.rfft(e[m, i])) * 2 / np.count_nonzero(m)
            w = 2 * np.pi * np.fft.rfftfreq(np.count_nonzero(m), t[1] - t[0])
            ax[3, i].loglog(w[1:], spec[1:] * 100, lw=0.8)
    for i, name in enumerate("xy"):
        ax[1, i].plot(ph, need[:, i] * 100, "k", lw=2, alpha=0.4, label="needed (true force through the loop)")
        ax[2, i].plot(ph, force[:, i], "tab:red")
        w = np.logspace(-1.5, 1, 100)
        ax[3, i].loglog(w, q_of(1.0, w), "k:", label="Q (q_sigma 1 s)")
        ax[0, i].set(ylabel=f"error {name} (cm)")
        ax[1, i].set(ylabel=f"compensation {name} (cm)")
        ax[2, i].set(ylabel="force (m/s²)", xlabel="phase along the circle (s)")
        ax[3, i].set(ylabel="error amplitude (cm)", xlabel="rad/s", ylim=(1e-4, 30))
    ax[0, 0].legend(fontsize=7, ncol=2)
    ax[1, 0].legend(fontsize=7)
    ax[3, 0].legend(fontsize=7)
    fig.suptitle(f"ilc, wind-field seed {a.seed}, {a.delay:g} s each way {a.tag}")
    fig.tight_layout()
    path = os.path.join(a.out, f"ilc_seed{a.seed}{a.tag}.png")
    fig.savefig(path, dpi=80)
    print(path)


if __name__ == "__main__":
    sys.exit(main())
