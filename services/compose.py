"""The composition module: the one place that builds a run's parts from its options.

The in-process loop and every mesh service call these factories, so both fly the same parts built the same way.
"""
from __future__ import annotations

from services import parts
from services.ground.core import GroundCore
from services.link.clock_model import ClockModel
from services.link.delivery import LinkReceiver
from services.link.netem import Link
from services.onboard.controller import OnboardController
from services.onboard.core import OnboardCore
from services.options import RunOptions
from services.plant.core import PlantCore
from services.plant.disturbance import Disturbance
from services.plant.model import Helicopter
from services.seeding import rng


def make_part(opts: RunOptions, kind: str):
    """The part of `kind` the options name, built from its option table."""
    part = parts.resolve(kind, getattr(opts, parts.KINDS[kind]))
    return part.make(opts.config_of(part), parts.context_of(opts))


def make_plant(opts: RunOptions) -> PlantCore:
    plant = PlantCore(Helicopter(opts.plant, opts.plant_dt), opts.disturbance, opts.seed, opts.dt)
    plant.disturbance = make_part(opts, "disturbance")
    return plant


def make_onboard(opts: RunOptions) -> OnboardCore:
    cfg = opts.onboard
    controller = make_part(opts, "onboard")
    sensing = None
    if not opts.sensors.ideal:
        from services.onboard.sensors import Sensing

        # The state estimator runs on the built-in controller's linear model.
        sensing = Sensing(opts.sensors, opts.seed, controller.design, opts.dt)
    return OnboardCore(controller, opts.gps_every, opts.path, cfg.link_timeout, cfg.fallback_tau, sensing)


def make_ground(opts: RunOptions) -> GroundCore:
    """The ground core with the run's compensator. rct-da is a ground of its own (GroundCoreDA: the delay
    estimator, the preview, learning through the loop model), beyond what the Compensator Protocol carries."""
    if opts.controller == "rct-da":
        from services.ground.rct import configure_torch
        from services.ground.rct_da import RCTDA, GroundCoreDA

        configure_torch()
        design = make_part(opts, "onboard").design  # the onboard's own linear model and LQR
        rct_da = RCTDA(opts.rct_da, opts.seed, opts.rct, design, opts.onboard.kp, opts.dt)
        return GroundCoreDA(opts.path, opts.dt, opts.gps_every, rct_da, make_clock(opts), opts.onboard.link_timeout)
    return GroundCore(opts.path, opts.dt, make_part(opts, "compensator"), opts.onboard.link_timeout,
                      make_clock(opts))

def lqr_pd(config, ctx: parts.Context) -> OnboardController:
    """The built-in onboard controller: LQR velocity loop + position P (services/onboard/controller.py)."""
    return OnboardController(Helicopter(ctx.plant, ctx.plant_dt), ctx.dt, config, delay=ctx.actuation_delay)


def vibration(config, ctx: parts.Context) -> Disturbance:
    """The built-in engine-vibration disturbance (services/plant/disturbance.py)."""
    return Disturbance(config, ctx.seed, ctx.plant_dt)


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
