"""The run's MAVLink signing key: 32 random bytes per run, hex in <out>/auth/mavlink.key, private like the zenoh
credentials beside it (services/mesh/security.py). A GCS needs the same key to be heard."""
from __future__ import annotations

import os

from services.mavlink.wire import new_key
from services.mesh import security

KEY_FILE = "mavlink.key"


def ensure(out: str) -> str:
    """The run's key in `out`, made fresh unless the run already has one (made before its mission upload)."""
    path = os.path.join(out, security.AUTH_DIR, KEY_FILE)
    return path if os.path.exists(path) else security.write_secret(out, KEY_FILE, new_key().hex() + "\n")


def load(out: str) -> bytes:
    try:
        return bytes.fromhex(security.read_secret(out, KEY_FILE).strip())
    except ValueError as exc:
        raise security.SecurityError(f"{out}/auth/{KEY_FILE}: not a hex key ({exc})") from None
