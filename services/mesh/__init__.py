"""Zenoh plumbing shared by the rotorlink services: config, Node (asyncio pub/sub), topology, supervisor.

The names below are imported on first use, so that a light module of the package (forkserver) can be imported
without zenoh: the launcher starts the fork server before its own heavy imports (services/launch.py)."""
import importlib

_WHERE = {"Node": "node", "Pub": "node", "Received": "node", "Subscription": "node", "run_service": "node",
          "ChildFailed": "supervisor", "Supervisor": "supervisor", "Endpoints": "topology", "Topology": "topology",
          "tcp_mesh": "topology", "unix_mesh": "topology", "add_zenoh_args": "zconfig",
          "build_config": "zconfig", "config_from_args": "zconfig", "validate_endpoint": "zconfig"}

__all__ = list(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'services.mesh' has no attribute {name!r}")
    return getattr(importlib.import_module(f"services.mesh.{module}"), name)
