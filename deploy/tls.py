"""Certificates for the secure multi-host profile (design §2 ``deploy/``: "secure").

A launch file with a ``[tls]`` table (``docs/deploy.md``, "Secure links (TLS)") links its
hosts' routers over ``tls/`` endpoints with mutual authentication: each router presents its
host's certificate, signed by the launch's own CA, both when it listens and when it connects,
and accepts only peers whose certificate chains to that CA. :func:`make_certs` creates such
a CA and one certificate per host with the ``cryptography`` package (a maintained library; no
``openssl`` command is needed); :func:`check_files` is what a launcher runs before it starts
anything, so a missing or unreadable file is reported by name instead of failing inside
``zenoh.open``.

Keys are EC P-256 (PKCS#8 PEM, which Zenoh's rustls reads). A host certificate carries the
host's addresses as subjectAltName, because the connecting router checks that the name it
dialled (``tls/192.0.2.1:7447`` -> IP 192.0.2.1) is in the listener's certificate, and both
serverAuth and clientAuth, because every host router is both a TLS server (it listens) and a
TLS client (it connects).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
import stat
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from transport.config import TlsFiles

CA_NAME = "dynobs launch CA"
CA_CERT = "ca.pem"
CA_KEY = "ca.key"
CA_DAYS = 3650
"""The CA outlives the host certificates: re-issuing a host's does not touch the others."""
HOST_DAYS = 825
"""Host certificates last about two years (the longest span common TLS clients accept)."""
_CURVE = ec.SECP256R1()
"""EC P-256 (prime256v1), which Zenoh's rustls accepts."""
_BACKDATE = dt.timedelta(minutes=5)
"""Certificates are valid from a little before now: a host whose clock is slightly behind
accepts them at once."""
_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
"""A host name as a launch file allows it (it becomes a file name here)."""


class TlsError(ValueError):
    """A certificate file that cannot be used, or a CA that cannot sign: says which."""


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


def _san(addresses: Sequence[str]) -> list[x509.GeneralName]:
    """Each address as an IP subjectAltName, or as a DNS name when it is not an IP."""
    entries: list[x509.GeneralName] = []
    for a in dict.fromkeys(addresses):
        bare = a.strip("[]")
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(bare)))
        except ValueError:
            entries.append(x509.DNSName(a))
    return entries


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    """`key` as unencrypted PKCS#8 PEM into a new file, mode 0600 from its creation."""
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                            serialization.NoEncryption())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as out:
        out.write(pem)
    path.chmod(0o600)


def _write_cert(path: Path, cert: x509.Certificate) -> None:
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    path.chmod(0o644)  # certificates are public; only the keys stay 0600


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _make_ca(ca_cert: Path, ca_key: Path) -> None:
    key = ec.generate_private_key(_CURVE)
    now = dt.datetime.now(dt.UTC)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (x509.CertificateBuilder()
            .subject_name(_name(CA_NAME)).issuer_name(_name(CA_NAME))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE).not_valid_after(now + dt.timedelta(CA_DAYS))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True, crl_sign=True,
                                         encipher_only=False, decipher_only=False),
                           critical=True)
            .add_extension(ski, critical=False)
            .sign(key, hashes.SHA256()))
    _write_key(ca_key, key)
    _write_cert(ca_cert, cert)


def _load_ca(ca_cert: Path, ca_key: Path) -> tuple[x509.Certificate, Any]:
    try:
        cert = x509.load_pem_x509_certificate(ca_cert.read_bytes())
        key = serialization.load_pem_private_key(ca_key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise TlsError(f"cannot use the CA in {ca_cert.parent}: {exc}") from exc
    return cert, key


def _make_host(cert_path: Path, key_path: Path, name: str, addresses: Sequence[str],
               ca: x509.Certificate, ca_key: Any) -> None:
    key = ec.generate_private_key(_CURVE)
    now = dt.datetime.now(dt.UTC)
    ca_ski = ca.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    cert = (x509.CertificateBuilder()
            .subject_name(_name(name)).issuer_name(ca.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - _BACKDATE).not_valid_after(now + dt.timedelta(HOST_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(_san(addresses)), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(
                ca_ski), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _write_key(key_path, key)
    _write_cert(cert_path, cert)


def make_certs(directory: Path, hosts: Mapping[str, Sequence[str]]) -> list[Path]:
    """A CA (``ca.pem``, ``ca.key``) and ``{host}.pem``/``{host}.key`` per host in
    `directory`, each host's addresses as subjectAltName and its name as common name (the
    name a secured router admits it by, docs/security.md); the files written.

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
    if not ca_cert.exists():
        _make_ca(ca_cert, ca_key)
        written += [ca_cert, ca_key]
    ca, signing_key = _load_ca(ca_cert, ca_key)
    for name, addresses in hosts.items():
        cert, key = host_cert(directory, name), host_key(directory, name)
        _make_host(cert, key, name, addresses, ca, signing_key)
        written += [cert, key]
    return written
