"""Zenoh plumbing shared by the rotorlink services: config, Node (asyncio pub/sub), topology, supervisor."""
from services.mesh.node import Node, Pub, Received, Subscription, run_service
from services.mesh.supervisor import ChildFailed, Supervisor
from services.mesh.topology import Endpoints, Topology, tcp_mesh, unix_mesh
from services.mesh.zconfig import add_zenoh_args, build_config, config_from_args, validate_endpoint

__all__ = ["Node", "Pub", "Received", "Subscription", "run_service", "ChildFailed", "Supervisor", "Endpoints",
           "Topology", "tcp_mesh", "unix_mesh", "add_zenoh_args", "build_config", "config_from_args",
           "validate_endpoint"]
