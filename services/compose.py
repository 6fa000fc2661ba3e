"""The composition module: the one place that builds a run's parts from its options.

The in-process loop and every mesh service call these factories, so both fly the same parts built the same way.
"""
from __future__ import annotations

from dataclasses import replace

from services.ground.core import GroundCore
from services.link.clock_model import ClockModel
from services.link.delivery import LinkReceiver
from services.link.netem import Link
from services.onboard.controller import OnboardController
from services.onboard.core import OnboardCore
from services.options import RunOptions
from services.plant.core import PlantCore
from services.plant.model import Helicopter
from services.seeding import rng


def make_plant(opts: RunOptions) -> PlantCore:
    return PlantCore(Helicopter(opts.plant, opts.plant_dt), opts.disturbance, opts.seed, opts.dt)


def make_onboard(opts: RunOptions) -> OnboardCore:
    heli = Helicopter(opts.plant, opts.plant_dt)
    cfg = opts.onboard
    controller = OnboardController(heli, opts.dt, cfg, delay=opts.actuation_delay)
    sensing = None
    if not opts.sensors.ideal:
        from services.onboard.sensors import Sensing

        sensing = Sensing(opts.sensors, opts.seed, controller.design, opts.dt)
    return OnboardCore(controller, opts.gps_every, opts.path, cfg.link_timeout, cfg.fallback_tau, sensing)


def make_ground(opts: RunOptions) -> GroundCore:
    rct = None
    if opts.controller == "rct":
        from services.ground.rct import RCT, configure_torch

        configure_torch()
        rct = RCT(replace(opts.rct, kp=opts.onboard.kp), opts.seed)  # v = kp e + kd e_dot uses the onboard's kp
    if opts.controller == "rct-da":
        from services.ground.rct import configure_torch
        from services.ground.rct_da import RCTDA, GroundCoreDA

        configure_torch()
        design = make_onboard(opts).controller.design  # the onboard's own linear model and LQR
        rct_da = RCTDA(opts.rct_da, opts.seed, opts.rct, design, opts.onboard.kp, opts.dt)
        return GroundCoreDA(opts.path, opts.dt, opts.gps_every, rct_da, make_clock(opts), opts.onboard.link_timeout)
    return GroundCore(opts.path, opts.dt, rct, opts.onboard.link_timeout, make_clock(opts))


def make_cores(opts: RunOptions):
    """The cores of one run, built the same way by the in-process loop and by each mesh service."""
    return make_plant(opts), make_onboard(opts), make_ground(opts)


def make_link(opts: RunOptions, direction: str) -> Link:
    """One direction's link core, seeded from the run ("up" or "down")."""
    return Link(getattr(opts.link, direction), rng(opts.seed, f"link-{direction}"))


def make_links(opts: RunOptions):
    return make_link(opts, "up"), make_link(opts, "down")


def make_clock(opts: RunOptions) -> ClockModel:
    """The ground's clock against the helicopter's (the run's time)."""
    return ClockModel(opts.link.clock_offset, opts.link.clock_drift_ppm)


def make_receiver(opts: RunOptions, direction: str, link: Link | None = None, **checks) -> LinkReceiver:
    """One direction's receiving end; the down link's sender (the ground) stamps in its own clock. `checks`:
    LinkReceiver's strict_seq and max_lead_ns (the mesh's guards against hostile stamps)."""
    link = link or make_link(opts, direction)
    clock = make_clock(opts)
    send_ns = clock.true_ns if direction == "down" and not clock.identity else None
    return LinkReceiver(link, opts.dt, direction, send_ns, **checks)
