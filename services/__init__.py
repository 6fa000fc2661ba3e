"""rotorlink's services. The Python API (services/api.py: fly, simulate, load, Flight) is reached from here and
imported on first use, so that a service process importing this package loads nothing more."""

__all__ = ["Flight", "fly", "load", "simulate"]


def __getattr__(name: str):
    if name in __all__:
        from services import api

        return getattr(api, name)
    raise AttributeError(f"module 'services' has no attribute {name!r}")
