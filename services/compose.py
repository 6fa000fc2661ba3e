"""The composition module: the one place that builds a run's parts from its options.

The in-process loop and every mesh service call these factories, so both fly the same parts built the same way.
"""
from __future__ import annotations

from services import parts
from services.ground.core import GroundCore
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
    return OnboardCore(make_part(opts, "onboard"), opts.gps_every)


def make_ground(opts: RunOptions) -> GroundCore:
    return GroundCore(opts.path, opts.dt, make_part(opts, "compensator"))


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
