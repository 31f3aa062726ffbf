"""Certificates for the bus's mutual TLS: one CA, a vehicle and a topside identity.

``oasis security init`` calls :func:`create_pki`. Keys are EC P-256 in PKCS#8 PEM (accepted by
Zenoh's TLS link, security-ecosystem.md 1) and written with mode 0600; certificates are 0644.
The vehicle certificate serves the router (its subjectAltName must hold every address a topside
dials) and authenticates the vehicle's worker processes; the topside one is a client identity.
Both carry serverAuth and clientAuth, since a peer-mode session both dials and accepts.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

VEHICLE_NAME = "oasis-vehicle"
TOPSIDE_NAME = "oasis-topside"
CA_NAME = "oasis-ca"
DEFAULT_ADDRESSES = ("127.0.0.1", "::1", "localhost", "192.168.2.2")  # loopback + the BlueOS tether default


@dataclass(frozen=True)
class PkiFiles:
    """Paths of one generated set (``<dir>/ca.pem`` ...)."""

    directory: Path

    @property
    def ca_pem(self) -> Path:
        return self.directory / "ca.pem"

    @property
    def vehicle_pem(self) -> Path:
        return self.directory / "vehicle.pem"

    @property
    def vehicle_key(self) -> Path:
        return self.directory / "vehicle.key"

    @property
    def topside_pem(self) -> Path:
        return self.directory / "topside.pem"

    @property
    def topside_key(self) -> Path:
        return self.directory / "topside.key"

    def all(self) -> list[Path]:
        return [self.directory / f"{s}.{e}" for s in ("ca", "vehicle", "topside") for e in ("pem", "key")]


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)  # O_CREAT's mode is masked by the umask, and an existing file keeps its own


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _san(addresses: list[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for a in addresses:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(a)))
        except ValueError:
            names.append(x509.DNSName(a))
    return x509.SubjectAlternativeName(names)


def _leaf(
    cn: str, addresses: list[str], ca_key: ec.EllipticCurvePrivateKey, ca_name: x509.Name, days: int, now: dt.datetime
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_encipherment=False,
                content_commitment=False,
                data_encipherment=False,
                key_agreement=True,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
        .add_extension(_san(addresses), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def create_pki(
    directory: str | os.PathLike,
    *,
    vehicle_addresses: list[str] | None = None,
    days: int = 3650,
    force: bool = False,
    vehicle_name: str = VEHICLE_NAME,
    topside_name: str = TOPSIDE_NAME,
) -> PkiFiles:
    """Generate ca/vehicle/topside ``.pem`` + ``.key`` in ``directory`` (created 0700).

    ``vehicle_addresses``: IPs and DNS names the vehicle is dialled at (subjectAltName).
    Refuses to overwrite an existing set unless ``force`` (a new CA locks every old topside out).
    """
    files = PkiFiles(Path(directory))
    existing = [p for p in files.all() if p.exists()]
    if existing and not force:
        raise FileExistsError(
            f"{', '.join(map(str, existing))} already exist (use --force to replace the whole set; "
            "every topside then needs the new files)"
        )
    files.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    now = dt.datetime.now(dt.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                key_encipherment=False,
                content_commitment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    addresses = list(dict.fromkeys([*(vehicle_addresses or []), *DEFAULT_ADDRESSES]))
    vkey, vcert = _leaf(vehicle_name, addresses, ca_key, ca_name, days, now)
    tkey, tcert = _leaf(topside_name, ["localhost"], ca_key, ca_name, days, now)
    pem = serialization.Encoding.PEM
    for stem, key, cert in (("ca", ca_key, ca), ("vehicle", vkey, vcert), ("topside", tkey, tcert)):
        _write(files.directory / f"{stem}.key", _key_pem(key), 0o600)
        _write(files.directory / f"{stem}.pem", cert.public_bytes(pem), 0o644)
    return files
