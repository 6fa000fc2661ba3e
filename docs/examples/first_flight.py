# %% [markdown]
# # A first flight from Python
#
# Fly the paper's circle with plain PD, then with the ground's neural compensation (RCT), then with a
# compensator of your own written below, and compare the three. Run it as a script
# (`.venv/bin/python docs/examples/first_flight.py`) or cell by cell in an editor that knows `# %%`.
# ROTORLINK_EXAMPLE_DURATION shortens the flights (simulated seconds; default: the whole 400 s circle), and
# ROTORLINK_EXAMPLE_OUT is where the figure goes (default: the current directory).

# %%
import os

import services

duration = float(os.environ["ROTORLINK_EXAMPLE_DURATION"]) if "ROTORLINK_EXAMPLE_DURATION" in os.environ else None
out_dir = os.environ.get("ROTORLINK_EXAMPLE_OUT", ".")

# %% [markdown]
# ## PD alone: the onboard's LQR velocity loop and position P loop
# `fly` takes the launcher's options as keywords (`--delay 1` is `delay=1`, `--set rct.lr=0.04` is
# `set={"rct.lr": 0.04}`). It flies in this process; `mesh=True` would fly every service as its own process.

# %%
pd_flight = services.fly("circle", duration=duration)
print(pd_flight)

# %% [markdown]
# ## PD + RCT: the ground's network learns on line what to add to the path

# %%
rct_flight = services.fly("circle", controller="rct", duration=duration)
print(rct_flight)


# %% [markdown]
# ## Your own compensator
# A compensator has one method, `step(now, fix) -> (cn, cn_dot)`, called at each ground sample (10 Hz) that
# brings a fresh GPS fix (services/parts.py, Compensator). `fix.path.pos - fix.pos` is the tracking error at the
# fix's time. RCT's on-line learning works like integral action on that error at about 0.5 /s, so here is
# integral action written out: the offset `cn` (m) the onboard adds to the path grows with the error.

# %%
class Integral:
    def __init__(self, gain=0.5, sample_dt=0.1):  # 1/s; s, the ground's sampling period
        self.gain, self.sample_dt = gain, sample_dt
        self.cn = [0.0, 0.0]

    def step(self, now, fix):
        for axis in range(2):
            self.cn[axis] += self.gain * self.sample_dt * (fix.path.pos[axis] - fix.pos[axis])
        return (self.cn[0], self.cn[1]), (0.0, 0.0)


# `simulate` takes parts as objects: here the compensator (a path or a disturbance could be yours too).
mine = services.simulate("circle", Integral(), duration=duration)
print(mine)

# %% [markdown]
# ## Compare

# %%
print(f"{'controller':<12} {'x rms':>7} {'x max':>7} {'y rms':>7} {'y max':>7}   [cm]")
for name, flight in (("PD", pd_flight), ("PD + RCT", rct_flight), ("PD + yours", mine)):
    e = flight.error_cm
    print(f"{name:<12} {e['x']['rms']:7.2f} {e['x']['max']:7.2f} {e['y']['rms']:7.2f} {e['y']['max']:7.2f}")

# `series` is a pandas DataFrame, one row per control tick (50 Hz), named columns (docs/api.md)
print(mine.series[["t", "x_d", "x", "cn_x"]].tail(3))

# %%
figure = pd_flight.plot(rct_flight, mine, labels=["PD", "PD + RCT", "PD + yours"])
png = os.path.join(out_dir, "first_flight.png")
figure.savefig(png, dpi=100)
print("wrote", png)
