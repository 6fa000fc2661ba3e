"""Who may join a run and who may put what: identities, credentials and zenoh access control from the graph.

Identities are the run's services (graph.SERVICES), the launcher and the observers (graph.OBSERVERS). Each proves
who it is when it joins:
- unix sockets (the launcher's runs): per-run random passwords (zenoh `transport/auth/usrpwd`) in `<out>/auth/`,
  a directory only its owner can read (0700, files 0600). A respawned service reads the same file, so it rejoins
  as the same identity.
- TCP across hosts: mutual TLS, one certificate per identity (common name = identity) signed by the deployment's
  CA (`python -m services.certs DIR`), given to each service with `--tls-dir DIR`.

Authorization (`access_control`, default deny) is generated per service from the graph: a service accepts a put
on a key only from the key's owner (ctl/<name> only from <name>), a subscription only on what that identity reads
(observers read everything). The ACL is applied by the receiving peer. usrpwd authenticates only the connecting
side of a link, so on the links a service opened itself (to an endpoint in the owner-only socket directory) the
peer is recognised by its zenoh id, fixed per identity and run in the same secret file; zenoh refuses a second
link from an id already connected, and an outsider is always the connecting side, hence known by its user name.
With mTLS both sides present certificates and the common name identifies every link.
"""
from __future__ import annotations

import json
import os
import secrets
import stat

from services import graph
from services import messages

AUTH_DIR = "auth"
IDENTITIES = "identities.json"  # {name: {"password": hex, "zid": hex}}
USERS = "users.txt"  # zenoh's usrpwd dictionary: one user:password per line
ENDPOINTS = "endpoints.json"  # in the run dir: {service: {"listen": [...], "connect": [...]}}
LAUNCHER = "launcher"
CA_CERT, CERT, KEY = "ca.pem", "{}.pem", "{}.key"


class SecurityError(ValueError):
    """Credentials or certificates missing, unreadable or readable by others; the message names the file."""


def identities() -> list[str]:
    """Every identity a run knows (rules and credentials are made for each, running or not)."""
    return list(dict.fromkeys([LAUNCHER, *graph.SERVICES, *graph.OBSERVERS]))


def owned(name: str, groups: dict | None = None) -> list[str]:
    """Key suffixes `name` may put: the data keys it owns and its own status; a composed process's identity (one
    of `groups`, name -> members) owns what its members own."""
    if groups and name in groups:
        return list(dict.fromkeys(k for m in groups[name] for k in owned(m)))
    return [*graph.published_by(name), graph.ctl(name)]


def reads(name: str, groups: dict | None = None) -> list[str]:
    """Key suffixes (or expressions) `name` may subscribe to: its inputs and every status (start-up barrier); a
    composed process's identity reads what its members read."""
    if groups and name in groups:
        return list(dict.fromkeys(k for m in groups[name] for k in reads(m)))
    if name in graph.OBSERVERS:
        return ["**"]
    return [*graph.read_by(name), graph.ctl("*")]


# --- the run's secrets ------------------------------------------------------------------------------------------

def _private_dir(path: str) -> str:
    os.makedirs(path, mode=0o700, exist_ok=True)
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.geteuid():
        raise SecurityError(f"{path}: not a directory owned by this user")
    os.chmod(path, 0o700)
    return path


def _write_private(path: str, text: str) -> None:
    tmp = f"{path}.{os.getpid()}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _zid() -> str:
    """A random zenoh id: 32 hex digits, the first not 0 (zenoh refuses leading zeros)."""
    return f"{secrets.randbelow(15) + 1:x}{secrets.token_hex(15)}{secrets.randbelow(16):x}"


def make_credentials(out: str, groups: dict | None = None) -> str:
    """Fresh random credentials for every identity in `<out>/auth/` (0700 dir, 0600 files); returns the dir.
    `groups` (name -> members): the run's composed processes, an identity each (docs/mesh.md)."""
    auth = _private_dir(os.path.join(out, AUTH_DIR))
    away = {m for members in (groups or {}).values() for m in members}  # composed: their process's identity
    ids = {n: {"password": secrets.token_hex(16), "zid": _zid()} for n in identities() if n not in away}
    for g, members in (groups or {}).items():
        ids[g] = {"password": secrets.token_hex(16), "zid": _zid(), "members": list(members)}
    _write_private(os.path.join(auth, IDENTITIES), json.dumps(ids, indent=1))
    _write_private(os.path.join(auth, USERS), "".join(f"{n}:{v['password']}\n" for n, v in ids.items()))
    return auth


def _check_private(path: str) -> None:
    try:
        st = os.stat(path)
    except OSError as exc:
        raise SecurityError(f"{path}: {exc.strerror}") from None
    if st.st_uid != os.geteuid() or st.st_mode & 0o077:
        raise SecurityError(f"{path}: must belong to this user and be unreadable by others (chmod 600/700)")


def load_credentials(auth_dir: str) -> dict:
    _check_private(auth_dir)
    path = os.path.join(auth_dir, IDENTITIES)
    _check_private(path)
    try:
        with open(path) as f:
            ids = json.load(f)
        if not all(isinstance(v.get("password"), str) and isinstance(v.get("zid"), str) for v in ids.values()):
            raise ValueError("every identity needs a password and a zid")
        if not all(set(v.get("members", ())) <= set(graph.SERVICES) for v in ids.values()):
            raise ValueError(f"a composed identity's members are services ({', '.join(graph.SERVICES)})")
    except (OSError, ValueError, AttributeError) as exc:
        raise SecurityError(f"{path}: {exc}") from None
    return ids


def composed(auth_dir: str) -> dict[str, list[str]]:
    """The run's composed processes (identity -> its services), from its credentials."""
    return {n: v["members"] for n, v in load_credentials(auth_dir).items() if "members" in v}


def write_endpoints(out: str, endpoints: dict[str, dict]) -> str:
    """`<out>/endpoints.json`: where each service of the run listens and whom it connects to (for tools)."""
    path = os.path.join(out, ENDPOINTS)
    _write_private(path, json.dumps(endpoints, indent=1))
    return path


def join_settings(out: str, identity: str = "viewer") -> tuple[str, list[str], dict]:
    """How a tool started by hand joins the live run in `out` as `identity` (an observer, say): the run id, the
    endpoints to connect to (every service's listening one) and the zenoh settings (credentials, access control)."""
    try:
        with open(os.path.join(out, ENDPOINTS)) as f:
            eps = json.load(f)
        run = next(iter(eps.values()))["run"]
        connect = [e for v in eps.values() for e in v["listen"]]
    except (OSError, ValueError, KeyError, StopIteration, TypeError) as exc:
        raise SecurityError(f"{out}: no readable {ENDPOINTS} ({exc})") from None
    auth = os.path.join(out, AUTH_DIR)
    extra = settings(identity, run, auth_dir=auth, connect=connect) if os.path.isdir(auth) else {}
    return run, connect, extra


def _endpoint_owners(auth_dir: str) -> dict[str, str]:
    """Listen endpoint -> service, from the run's endpoints.json (next to the auth dir), if there is one."""
    path = os.path.join(os.path.dirname(os.path.abspath(auth_dir)), ENDPOINTS)
    try:
        with open(path) as f:
            eps = json.load(f)
        return {e: name for name, v in eps.items() for e in v.get("listen", [])}
    except (OSError, ValueError, AttributeError):
        return {}


# --- zenoh settings ---------------------------------------------------------------------------------------------

def acl(me: str, run: str, subjects: dict[str, list[dict]], groups: dict | None = None) -> dict:
    """The access_control block of `me`: for each identity and the subjects that recognise it, ingress puts on
    what it owns and subscriptions on what it reads; egress of what `me` owns and reads. Default deny."""
    def keys(suffixes):
        return [messages.key(run, s) for s in suffixes]

    rules = [{"id": "out", "permission": "allow", "flows": ["egress"], "messages": ["put"],
              "key_exprs": keys(owned(me, groups))},
             {"id": "out-sub", "permission": "allow", "flows": ["egress"], "messages": ["declare_subscriber"],
              "key_exprs": keys(reads(me, groups))}]
    subs, policies = [], []
    for name, matchers in subjects.items():
        rules.append({"id": f"put-{name}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": keys(owned(name, groups))})
        rules.append({"id": f"sub-{name}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["declare_subscriber"], "key_exprs": keys(reads(name, groups))})
        ids = []
        for i, m in enumerate(matchers):
            subs.append({"id": f"{name}-{i}", **m})
            ids.append(f"{name}-{i}")
        policies.append({"id": f"p-{name}", "rules": [f"put-{name}", f"sub-{name}", "out", "out-sub"],
                         "subjects": ids})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subs, "policies": policies}


def _usrpwd(me: str, auth_dir: str, connect, subjects: dict) -> dict:
    """Identity `me` on the run's unix sockets: its password and fixed zenoh id; each peer recognised by user name,
    and by zenoh id on the links `me` opens itself."""
    ids = load_credentials(auth_dir)
    if me not in ids:
        raise SecurityError(f"{auth_dir}: no credentials for {me!r}")
    users = os.path.join(auth_dir, USERS)
    _check_private(users)
    owners = _endpoint_owners(auth_dir)
    opened = {owners[e] for e in connect if e in owners}
    for n, matchers in subjects.items():
        if n in ids:
            matchers.append({"usernames": [n]})
            if n in opened:
                matchers.append({"zids": [ids[n]["zid"]]})
    return {"id": ids[me]["zid"],
            "transport/auth/usrpwd": {"user": me, "password": ids[me]["password"], "dictionary_file": users}}


def _tls(me: str, tls_dir: str, subjects: dict) -> dict:
    """Identity `me` across hosts: mutual TLS with its own certificate; each peer recognised by common name."""
    ca = os.path.join(tls_dir, CA_CERT)
    cert, key = os.path.join(tls_dir, CERT.format(me)), os.path.join(tls_dir, KEY.format(me))
    for path in (ca, cert, key):
        if not os.path.isfile(path):
            raise SecurityError(f"--tls-dir {tls_dir!r}: no {os.path.basename(path)} (python -m services.certs)")
    _check_private(key)
    for n, matchers in subjects.items():
        matchers.append({"cert_common_names": [n]})
    return {"transport/link/tls": {
        "root_ca_certificate": ca, "listen_certificate": cert, "listen_private_key": key,
        "connect_certificate": cert, "connect_private_key": key, "enable_mtls": True,
        "verify_name_on_connect": True}}


def settings(me: str, run: str, *, auth_dir: str | None = None, tls_dir: str | None = None, connect=(),
             listen=()) -> dict:
    """The zenoh settings that make `me` an authenticated, access-controlled member of run `run` ({} when
    neither credentials nor certificates are given: an open mesh, as before)."""
    if not (auth_dir or tls_dir):
        return {}
    try:
        groups = composed(auth_dir) if auth_dir else {}
    except SecurityError:
        if me in identities():
            raise
        groups = {}  # not an identity, nor a group one could read of: unknown
    known = [*identities(), *groups]
    if me not in known:
        raise SecurityError(f"unknown identity {me!r}: expected one of {known}")
    if tls_dir and not auth_dir:
        plain = [e for e in (*listen, *connect) if not e.startswith("tls/")]
        if plain:  # such a link would carry no identity, and the access control would deny everything on it
            raise SecurityError(f"--tls-dir: endpoint {plain[0]!r} is not tls/HOST:PORT (or add --auth-dir)")
    subjects: dict[str, list[dict]] = {n: [] for n in known if n != me}
    out: dict = {}
    if auth_dir:
        out.update(_usrpwd(me, auth_dir, connect, subjects))
    if tls_dir:
        out.update(_tls(me, tls_dir, subjects))
    subjects = {n: m for n, m in subjects.items() if m}  # an identity with no credential joins nowhere
    out["access_control"] = acl(me, run, subjects, groups)
    out["scouting/gossip/enabled"] = False  # explicit endpoints only: never connect to a peer someone gossiped
    return out


def write_secret(out: str, name: str, text: str) -> str:
    """`<out>/auth/<name>`: a run secret other than zenoh's (the MAVLink signing key), private like them."""
    path = os.path.join(_private_dir(os.path.join(out, AUTH_DIR)), name)
    _write_private(path, text)
    return path


def read_secret(out: str, name: str) -> str:
    path = os.path.join(out, AUTH_DIR, name)
    _check_private(os.path.dirname(path))
    _check_private(path)
    try:
        with open(path) as f:
            return f.read()
    except OSError as exc:
        raise SecurityError(f"{path}: {exc.strerror}") from None


# --- the launcher's side ----------------------------------------------------------------------------------------

class RunSecurity:
    """What the launcher sets up for one run: credentials (unless `secure` is off) and endpoints.json."""

    def __init__(self, out: str, run: str, topo, secure: bool = True, groups: dict | None = None):
        self.run = run
        self.topo = topo
        self.auth_dir = make_credentials(out, groups) if secure else None
        write_endpoints(out, {n: {"run": run, "listen": e.listen, "connect": e.connect}
                              for n, e in topo.services.items()})

    def settings(self, name: str) -> dict:
        """zenoh settings for identity `name` (the launcher's own session)."""
        return settings(name, self.run, auth_dir=self.auth_dir, connect=self.topo[name].connect)

    def args(self) -> list[str]:
        """Command-line arguments that give a child service the run's credentials."""
        return ["--auth-dir", self.auth_dir] if self.auth_dir else []


class RunDirLock:
    """An exclusive lock on `<out>/.lock` for the run's lifetime: a second launcher on the same --out stops with
    one line and touches nothing of the live run. Released by the kernel if the launcher dies; removed at the end."""

    def __init__(self, out: str):
        self.path = os.path.join(out, ".lock")
        self._fd: int | None = None

    def __enter__(self) -> "RunDirLock":
        import fcntl

        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise SecurityError(f"run directory {os.path.dirname(self.path)!r} is in use by a live run "
                                    f"(launcher pid {holder}); choose another --out") from None
            try:
                if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                    break
            except FileNotFoundError:
                pass
            os.close(fd)  # locked a file its holder had just removed at its end: lock the new one
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            try:
                os.unlink(self.path)  # still held: a launcher that opened it meanwhile sees it gone (__enter__)
            except OSError:
                pass
            os.close(self._fd)
            self._fd = None
