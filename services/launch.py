"""`python -m services.launch {step,circle} [options]`: fly a scenario, print a summary, write the run dir.

Without --in-process the services run as separate processes on a Zenoh peer mesh (services.mesh_run);
--in-process composes the same cores in one loop (the reference). Every option can come from a TOML file
(--config); command-line flags win over it.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys

if __name__ == "__main__":  # a Ctrl-C before usage.run takes it (the imports below) waits for it there
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

from services import usage  # the rest is imported in main: a Ctrl-C during the imports is one line, exit 130

LINK_FLAGS = {  # flag -> link parameter applied to both directions
    "delay": float, "jitter": float, "loss": float, "duplicate": float, "reorder": float,
    "distribution": str, "rate": float,
}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.launch", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="step, circle, figure8, waypoints or module:Class (services/parts.py)")
    p.add_argument("--controller", help="pd (LQR + position P), rct (pd + ground neural compensation), rct-da "
                   "(delay-aware rct), pi, pi-smith (integral baselines) or module:Class, a compensator of your own flown with pd (services/parts.py)")
    p.add_argument("--seed", type=int, help="seed of every random source (default 0)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's length)")
    p.add_argument("--out", help="run directory (default runs/<scenario>-<controller>-<time>/)")
    p.add_argument("--in-process", action="store_true", help="run the cores in one process (reference loop)")
    p.add_argument("--clock", help="sim (virtual time, lockstep, default) or wall (1x real time); mesh only")
    p.add_argument("--processes", help="mesh: which services share a process: auto (default: the aircraft "
                   "composed in sim clock, one each at 1x), separate, aircraft, station, or a [processes] table "
                   "in --config (docs/mesh.md)")
    p.add_argument("--config", help="TOML file with any of the options below")
    p.add_argument("--link-config", help="TOML file with the [link] table only (netem-style parameters)")
    p.add_argument("--no-logger", action="store_true", help="mesh: do not record the run to MCAP")
    p.add_argument("--no-disturbance", action="store_true", help="switch the engine-vibration disturbance off")
    for name, kind in LINK_FLAGS.items():
        p.add_argument(f"--{name}", type=kind, help=f"link {name} for both directions (see docs/link.md)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any option by its dotted name, e.g. --set rct.lr=0.005 --set link.up.delay=0.5")
    p.add_argument("--quiet", action="store_true", help="no progress lines on a mesh run")
    p.add_argument("--live", metavar="[HOST:]PORT",
                   help="mesh: serve a live Foxglove view of the run here (docs/live-view.md)")
    p.add_argument("--mavlink", metavar="ENDPOINT", help="mesh: also serve the aircraft as a MAVLink 2 vehicle at "
                   "udpout:|udpin:|tcp:|tcpin:HOST:PORT (docs/mavlink.md)")
    p.add_argument("--vehicle", metavar="mavlink:ENDPOINT",
                   help="fly the ground station against an external MAVLink vehicle instead (docs/mavlink.md)")
    return p


def options_from_args(args):
    from services.options import build

    return build(tree_from_args(args))


def tree_from_args(args) -> dict:
    """The options tree the flags describe, before the checks (services/api.py builds its keywords' tree here)."""
    from services.options import OptionError, load_toml, merge, parse_value, set_path

    tree = {}
    if args.config:
        tree = merge(tree, load_toml(args.config, "--config"))
    if args.link_config:
        tree = merge(tree, {"link": load_toml(args.link_config, "--link-config")})
    tree["scenario"] = args.scenario
    for name in ("controller", "seed", "duration", "out", "clock", "processes"):
        value = getattr(args, name)
        if value is not None:
            tree[name] = value
    if args.in_process:
        tree["mode"] = "in-process"
    else:
        tree.setdefault("mode", "mesh")
    if args.no_logger:
        tree["logger"] = False
    if args.mavlink is not None:
        set_path(tree, "mavlink.endpoint", args.mavlink)
    if args.no_disturbance:
        set_path(tree, "disturbance.enabled", False)
    for name in LINK_FLAGS:
        value = getattr(args, name)
        if value is not None:
            set_path(tree, f"link.{name}", value)
    for item in args.set:
        if "=" not in item:
            raise OptionError(f"--set {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        set_path(tree, k.strip(), parse_value(v.strip()))
    return tree


def default_out(opts) -> str:
    from services.clock import wall_stamp

    stamp = wall_stamp()
    return os.path.join("runs", f"{opts.scenario}-{opts.controller}-{stamp}")


# Exit codes (docs/faults.md).
EXIT_OK = 0  # the flight completed (faults, if any, recovered: summary.json lists them)
EXIT_ABORTED = 1  # the flight did not complete: an aircraft service was lost, or any service in sim clock
EXIT_USAGE = usage.EXIT_USAGE  # a bad option, config or path
EXIT_SERVICE_LOST = 3  # the flight completed, but the ground or the logger stayed down, or the disk was full
EXIT_INTERRUPTED = usage.EXIT_INTERRUPTED  # Ctrl-C


def print_summary(summary: dict, out: str) -> None:
    from services import outputs

    e = summary["error_cm"]
    print(f"{summary['scenario']} / {summary['controller']} / delay {summary['delay_s']} s / seed {summary['seed']}"
          f" / {summary['mode']} ({summary['clock']} clock)")
    print(f"  simulated {summary['sim_s']:.1f} s in {summary['wall_s']:.2f} s wall"
          f" ({summary['speed_factor']:.0f}x real time)")
    print("  tracking error   rms [cm]   max [cm]")
    for axis in "xy":
        print(f"    {axis}            {e[axis]['rms']:8.2f}   {e[axis]['max']:8.2f}")
    for f in summary.get("faults", []):
        print(f"  fault at {f['t']:7.2f} s  {f['source']}: {f['what']}")
    if summary.get("status", "completed") != "completed":
        print(f"  status: {summary['status']}")
    problems = summary.get("problems", [])
    if problems:
        print(f"  not written: {'; '.join(problems)}")
    files = [f for f in (outputs.SUMMARY, outputs.SERIES) if not any(p.startswith(f + ":") for p in problems)]
    print(f"  wrote {', '.join(f'{out}/{f}' for f in files)}")


def check_live(live: str, opts) -> None:
    """--live: the mesh only, a valid address, and a port free now (the viewer would fail after the start)."""
    import socket

    from services.viewer.server import AddressError, parse_address

    try:
        if opts.mode != "mesh":
            raise AddressError("--live: the live view needs the mesh (drop --in-process)")
        host, port = parse_address(live)
    except AddressError as exc:
        raise usage.UsageError(str(exc)) from None
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does: TIME_WAIT is not in use
        try:
            s.bind((host, port))
        except OSError as exc:
            raise usage.UsageError(f"--live {host}:{port}: cannot serve there ({exc.strerror or exc})") from None


def prepare_out(out: str, mesh: bool) -> None:
    """The run directory, writable, with summary.json's space claimed: every later failure can be told there.
    Not a live run's (its summary is its own)."""
    from services import outputs

    usage.out_dir(out, "--out")
    try:
        if mesh:
            from services.mesh.security import RunDirLock, SecurityError

            try:
                with RunDirLock(out):
                    pass
            except SecurityError as exc:
                raise usage.UsageError(str(exc)) from None
        outputs.reserve(out)
    except OSError as exc:
        raise usage.UsageError(f"--out {out!r}: cannot write there ({outputs.describe(exc)})") from None


TORCH_CONTROLLERS = ("rct", "rct-da", "ilc")  # their ground imports torch (a guess from the flag: wrong costs time)


def early_fork_server(args):
    """The fork server, started before the launcher's own imports (about half a second here) so that its imports
    (the services', and torch for a ground that needs it) run beside them on another core; None where the run
    would not fork its services (in process, at 1x, an external vehicle). The mesh run uses it or closes it."""
    if args.in_process or args.clock == "wall" or args.vehicle is not None:
        return None
    import tempfile
    import threading

    from services.mesh import forkserver

    if threading.current_thread() is threading.main_thread():
        # What run_mesh sets a moment later: the zygote and the services it forks must not inherit an ignored SIGINT.
        signal.signal(signal.SIGINT, signal.default_int_handler)

    preload = [f"services.{n}.service" for n in ("logger", "ground", "onboard", "plant")]
    if args.controller in TORCH_CONTROLLERS:
        preload.append("torch")
    fd, err_log = tempfile.mkstemp(prefix="rotorlink-forkserver-", suffix=".err.log")
    os.close(fd)
    return forkserver.ForkServer(preload, err_log)


def fly(args) -> int:
    server = early_fork_server(args)
    log = server.err_log if server is not None else None
    try:
        return _fly(args, server)
    finally:
        if server is not None:  # a run that did not use it (or has ended): nothing is left behind
            server.close()
            if server.err_log == log:  # not moved into a run directory
                _remove(log)


def _fly(args, server) -> int:
    with usage.sigint_after():  # the heavy imports, a Ctrl-C among them held until they are done
        from services import outputs

        opts = options_from_args(args)
        if opts.mode == "in-process":
            from services.inprocess import run
        else:
            from services.mesh_run import MeshError, run_mesh
    if args.live is not None:
        check_live(args.live, opts)
    out = opts.out or default_out(opts)
    if args.vehicle is not None:
        from services.mavlink.ground import fly_vehicle

        if opts.mavlink.endpoint or opts.mode != "mesh":
            raise usage.UsageError("--vehicle: the ground flies an external vehicle alone (no --mavlink, "
                                   "no --in-process)")
        if opts.part("compensator").ground:  # rct-da, pi-smith, ilc: a preview played out by rotorlink's onboard
            raise usage.UsageError(f"--vehicle: controller {opts.controller!r} sends a preview that only "
                                   "rotorlink's onboard plays out at its time; an external vehicle flies pd, rct, pi "
                                   "or a compensator plug-in")
        prepare_out(out, False)
        summary, series = fly_vehicle(opts, args.vehicle, out, quiet=args.quiet)
        problems = outputs.write_run(out, summary, series)
        print_summary(summary, out)
        return EXIT_SERVICE_LOST if problems else EXIT_OK
    prepare_out(out, opts.mode == "mesh")
    if opts.mavlink.endpoint:
        opts = mavlink_preflight(args, opts, out)
    try:
        if opts.mode == "in-process":
            summary, series = run(opts)
        else:
            try:
                summary, series = run_mesh(opts, out, quiet=args.quiet, live=args.live, fork_server=server)
            except MeshError as exc:
                problems = outputs.write_run(out, exc.summary)
                print(f"error: {exc}", file=sys.stderr)
                _say_disk_full(problems, out)
                return EXIT_INTERRUPTED if exc.summary.get("status") == "interrupted" else EXIT_ABORTED
    except KeyboardInterrupt:  # before the mesh took over its Ctrl-C (in-process, or importing it)
        outputs.write_run(out, {"status": "interrupted", "mode": opts.mode, "scenario": opts.scenario,
                                "controller": opts.controller})
        raise
    problems = outputs.write_run(out, summary, series)
    print_summary(summary, out)
    _say_disk_full(problems, out)
    if problems or summary.get("status", "completed") != "completed":
        return EXIT_SERVICE_LOST
    return EXIT_OK


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def mavlink_preflight(args, opts, out: str):
    """--mavlink: the endpoint must open now (not after the flight's start); with mavlink.mission = "wait" the
    uploaded mission becomes the path (services/mavlink/preflight.py)."""
    from services.mavlink import key as mavlink_key
    from services.mavlink.port import Port, PortError
    from services.options import build, set_path

    try:
        Port(opts.mavlink.endpoint).close()
    except PortError as exc:
        raise usage.UsageError(str(exc)) from None
    if opts.mavlink.signing:
        print(f"  MAVLink signing key: {mavlink_key.ensure(out)}")
    if opts.mavlink.mission != "wait":
        return opts
    from services.mavlink.preflight import receive_mission

    tree = tree_from_args(args)
    tree["scenario"] = "waypoints"
    set_path(tree, "waypoints.file", receive_mission(opts.mavlink, out))
    tree.pop("duration", None)
    return build(tree)


def _say_disk_full(problems: list[str], out: str) -> None:
    full = [p for p in problems if "disk full" in p]
    if full:
        print(f"error: disk full in {out}: {'; '.join(full)}", file=sys.stderr)


def main(argv=None) -> int:
    return usage.run(lambda a: fly(parser().parse_args(a)), argv)


if __name__ == "__main__":
    usage.exit_with(main())
