"""Certificates for the secure multi-host profile (design §2 ``deploy/``: "secure").

A launch file with a ``[tls]`` table (``docs/deploy.md``, "Secure links (TLS)") links its
hosts' routers over ``tls/`` endpoints with mutual authentication: each router presents its
host's certificate, signed by the launch's own CA, both when it listens and when it connects,
and accepts only peers whose certificate chains to that CA. :func:`make_certs` creates such
a CA and one certificate per host with ``openssl`` (a subprocess: no Python crypto package is
needed); :func:`check_files` is what a launcher runs before it starts anything, so a missing
or unreadable file is reported by name instead of failing inside ``zenoh.open``.

Keys are EC P-256 (PKCS#8 PEM, which Zenoh's rustls reads). A host certificate carries the
host's addresses as subjectAltName, because the connecting router checks that the name it
dialled (``tls/192.0.2.1:7447`` -> IP 192.0.2.1) is in the listener's certificate, and both
serverAuth and clientAuth, because every host router is both a TLS server (it listens) and a
TLS client (it connects).
"""

from __future__ import annotations

import ipaddress
import os
import re
import secrets
import shutil
import stat
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

from transport.config import TlsFiles

OPENSSL = "openssl"
CA_CERT = "ca.pem"
CA_KEY = "ca.key"
CA_DAYS = 3650
"""The CA outlives the host certificates: re-issuing a host's does not touch the others."""
HOST_DAYS = 825
"""Host certificates last about two years (the longest span common TLS clients accept)."""
_CURVE = "prime256v1"
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
"""A host name as a launch file allows it (it becomes a file name here)."""


class TlsError(ValueError):
    """A certificate file that cannot be used, or a failed ``openssl`` run: says which."""


def host_cert(directory: Path, host: str) -> Path:
    return directory / f"{host}.pem"


def host_key(directory: Path, host: str) -> Path:
    return directory / f"{host}.key"


def check_files(files: TlsFiles, source: str) -> list[str]:
    """TlsError naming `source` (the launch file) and the file that is missing, unreadable
    or not PEM; returns warnings (a private key others may read)."""
    warnings: list[str] = []
    for what, path, marker in (("ca", files.ca, "CERTIFICATE"),
                               ("cert", files.cert, "CERTIFICATE"),
                               ("key", files.key, "PRIVATE KEY")):
        try:
            text = path.read_text(errors="replace")
        except OSError as exc:
            raise TlsError(f"{source}: tls.{what}: cannot read {path}: "
                           f"{exc.strerror or exc}") from exc
        if f"-----BEGIN {marker}" not in text and not (
                marker == "PRIVATE KEY" and "PRIVATE KEY-----" in text):
            raise TlsError(f"{source}: tls.{what}: {path} is not a PEM {marker.lower()} "
                           f"(no '-----BEGIN {marker}' line)")
    mode = files.key.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        warnings.append(f"{source}: tls.key: {files.key} is readable by other users "
                        f"(mode {stat.S_IMODE(mode):o}); chmod 600 it")
    return warnings


def parse_hosts(items: Sequence[str], known: Mapping[str, Sequence[str]] | None = None
                ) -> dict[str, list[str]]:
    """``NAME`` or ``NAME=ADDR`` items (repeat a name for more addresses) -> addresses per
    host. A bare NAME takes its addresses from `known` (a launch file's listen endpoints);
    without `known`, no NAMEs at all means every host of `known`."""
    hosts: dict[str, list[str]] = {}
    if not items:
        if not known:
            raise TlsError("--hosts: give NAME=ADDRESS for every host (or a launch file)")
        items = list(known)
    for item in items:
        name, sep, addr = item.partition("=")
        name = name.strip()
        if not _NAME.match(name):
            raise TlsError(f"--hosts: {item!r}: a host name uses letters, digits, '-' and "
                           "'_' only")
        if sep:
            if not addr.strip():
                raise TlsError(f"--hosts: {item!r}: empty address")
            hosts.setdefault(name, []).append(addr.strip())
        elif known is not None and name in known:
            hosts.setdefault(name, []).extend(known[name])
        else:
            where = f"; the launch file has {', '.join(known)}" if known else ""
            raise TlsError(f"--hosts: {name}: no address; give {name}=ADDRESS{where}")
    for name, addrs in hosts.items():
        if not addrs:
            raise TlsError(f"--hosts: {name}: no address it can be reached at (its listen "
                           f"endpoints are wildcards); give {name}=ADDRESS")
    return hosts


def _san(addresses: Sequence[str]) -> str:
    entries: list[str] = []
    for a in dict.fromkeys(addresses):
        bare = a.strip("[]")
        try:
            ipaddress.ip_address(bare)
        except ValueError:
            entries.append(f"DNS:{a}")
        else:
            entries.append(f"IP:{bare}")
    return ",".join(entries)


def _openssl(args: Sequence[str], cwd: Path) -> None:
    exe = shutil.which(OPENSSL)
    if exe is None:
        raise TlsError(f"{OPENSSL} is not installed (it makes the certificates)")
    proc = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        raise TlsError(f"openssl {args[0]} failed: {proc.stderr.strip() or proc.stdout}")


# A config of our own, so the system's openssl.cnf (its default extensions, its
# distinguished-name prompts) cannot change what we issue.
_CNF = """\
[req]
distinguished_name = dn
prompt = no
[dn]
CN = {cn}
[ca_ext]
basicConstraints = critical,CA:TRUE,pathlen:0
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
"""
_HOST_EXT = """\
[host_ext]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = serverAuth,clientAuth
subjectAltName = {san}
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
"""


def make_certs(directory: Path, hosts: Mapping[str, Sequence[str]]) -> list[Path]:
    """A CA (``ca.pem``, ``ca.key``) and ``{host}.pem``/``{host}.key`` per host in
    `directory`, each host's addresses as subjectAltName; the files written.

    An existing CA (both files) is reused, so a host can be added later; an existing host
    certificate is never overwritten (TlsError naming it). Private keys are mode 0600.
    """
    if not hosts:
        raise TlsError("--hosts: no hosts to make certificates for")
    directory.mkdir(parents=True, exist_ok=True)
    for name in hosts:
        for path in (host_cert(directory, name), host_key(directory, name)):
            if path.exists():
                raise TlsError(f"{path} exists; remove it to issue host {name} a new one")
    ca_cert, ca_key = directory / CA_CERT, directory / CA_KEY
    if ca_cert.exists() != ca_key.exists():
        missing = ca_key if ca_cert.exists() else ca_cert
        raise TlsError(f"{missing} is missing but its pair exists; remove both to make a "
                       "new CA")
    written: list[Path] = []
    old_umask = os.umask(0o077)  # keys are created private, never briefly world-readable
    try:
        with tempfile.TemporaryDirectory(prefix="dynobs-tls-") as tmp_name:
            tmp = Path(tmp_name)
            if not ca_cert.exists():
                (tmp / "ca.cnf").write_text(_CNF.format(cn="dynobs launch CA"))
                _openssl(["req", "-x509", "-config", "ca.cnf", "-extensions", "ca_ext",
                          "-newkey", "ec", "-pkeyopt", f"ec_paramgen_curve:{_CURVE}",
                          "-nodes", "-keyout", str(ca_key), "-out", str(ca_cert),
                          "-days", str(CA_DAYS), "-sha256"], tmp)
                written += [ca_cert, ca_key]
            for name, addresses in hosts.items():
                cert, key = host_cert(directory, name), host_key(directory, name)
                cnf = tmp / f"{name}.cnf"
                cnf.write_text(_CNF.format(cn=name) + _HOST_EXT.format(san=_san(addresses)))
                _openssl(["req", "-new", "-config", cnf.name, "-newkey", "ec", "-pkeyopt",
                          f"ec_paramgen_curve:{_CURVE}", "-nodes", "-keyout", str(key),
                          "-out", f"{name}.csr"], tmp)
                _openssl(["x509", "-req", "-in", f"{name}.csr", "-CA", str(ca_cert),
                          "-CAkey", str(ca_key), "-set_serial",
                          f"0x{secrets.token_hex(16)}", "-days", str(HOST_DAYS), "-sha256",
                          "-extfile", cnf.name, "-extensions", "host_ext", "-out", str(cert)],
                         tmp)
                written += [cert, key]
    finally:
        os.umask(old_umask)
    for path in written:
        # Certificates are public; only the keys stay 0600.
        path.chmod(0o600 if path.suffix == ".key" else 0o644)
    return written
