"""`python -m services.certs DIR [--host H ...]`: a CA and one certificate per identity for mutual TLS.

Writes DIR/ca.pem, DIR/ca.key and for each identity (services/mesh/security.py: the launcher, the services, the
observers) DIR/<name>.pem and DIR/<name>.key: EC P-256 keys, common name = the identity, subject alternative
names = every --host (IP addresses or DNS names the services listen on; default 127.0.0.1 and localhost), usable
as server and client. DIR is 0700, keys 0600. Copy ca.pem and one identity's pair to each host; keep ca.key off
the hosts (it signs new members). Needs the `openssl` command.
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import shutil
import subprocess
import sys
import tempfile

from services.mesh import security

DAYS = 825
CURVE = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]


class CertError(RuntimeError):
    pass


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not installed")
    r = subprocess.run([exe, *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {r.stderr.strip()[-500:]}")


def _san(hosts) -> str:
    out = []
    for h in hosts:
        try:
            ipaddress.ip_address(h)
            out.append(f"IP:{h}")
        except ValueError:
            out.append(f"DNS:{h}")
    return ",".join(out)


def make_ca(d: str, name: str = "rotorlink-ca") -> None:
    _openssl("req", "-x509", *CURVE, "-keyout", os.path.join(d, "ca.key"), "-out", os.path.join(d, security.CA_CERT),
             "-days", str(DAYS), "-subj", f"/CN={name}",
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")


def make_cert(d: str, name: str, hosts) -> None:
    key, cert = os.path.join(d, security.KEY.format(name)), os.path.join(d, security.CERT.format(name))
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = os.path.join(tmp, "req.csr"), os.path.join(tmp, "ext.cnf")
        with open(ext, "w") as f:
            f.write(f"basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
                    f"extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName={_san(hosts)}\n")
        _openssl("req", "-new", *CURVE, "-keyout", key, "-out", csr, "-subj", f"/CN={name}")
        _openssl("x509", "-req", "-in", csr, "-CA", os.path.join(d, security.CA_CERT), "-CAkey",
                 os.path.join(d, "ca.key"), "-CAcreateserial", "-out", cert, "-days", str(DAYS), "-extfile", ext)
    os.chmod(key, 0o600)


def make_all(d: str, hosts=("127.0.0.1", "localhost"), names=None) -> list[str]:
    """CA (unless DIR has one already) and a certificate per identity; returns the identities."""
    os.makedirs(d, mode=0o700, exist_ok=True)
    os.chmod(d, 0o700)
    if not os.path.exists(os.path.join(d, "ca.key")):
        make_ca(d)
    os.chmod(os.path.join(d, "ca.key"), 0o600)
    names = list(names or security.identities())
    for n in names:
        make_cert(d, n, hosts)
    srl = os.path.join(d, "ca.srl")
    if os.path.exists(srl):
        os.remove(srl)
    return names


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.certs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir", help="output directory (created 0700)")
    p.add_argument("--host", action="append", default=[],
                   help="IP address or DNS name a service listens on (repeatable; default 127.0.0.1, localhost)")
    p.add_argument("--name", action="append", default=[], help="only these identities (default: all)")
    a = p.parse_args(argv)
    unknown = sorted(set(a.name) - set(security.identities()))
    if unknown:
        print(f"error: unknown identities {unknown}; expected {security.identities()}", file=sys.stderr)
        return 2
    try:
        names = make_all(a.dir, a.host or ("127.0.0.1", "localhost"), a.name or None)
    except (CertError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {a.dir}/ca.pem and certificates for {', '.join(names)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
