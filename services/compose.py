"""The composition module: it wires one run's cores together from its options, and builds nothing itself.

Each core's factory lives beside its class and takes the run's options (services.options.RunOptions); the parts
the options name come from services.parts. The in-process loop calls these; each mesh service calls its own
core's factory, so both fly the same cores built the same way.
"""
from __future__ import annotations

from services.ground.core import make_ground
from services.link.delivery import make_receiver
from services.link.netem import make_link
from services.onboard.core import make_onboard
from services.plant.core import make_plant


def make_cores(opts):
    """(plant, onboard, ground) of one run."""
    return make_plant(opts), make_onboard(opts), make_ground(opts)


def make_links(opts):
    """(up, down): the two directions' link cores."""
    return make_link(opts, "up"), make_link(opts, "down")


def make_receivers(opts, up, down):
    """The receiving ends of the links `up` and `down`, as the in-process loop holds them."""
    return make_receiver(opts, "up", up), make_receiver(opts, "down", down)
