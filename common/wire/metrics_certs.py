"""Who may read the metrics: a key set's metrics CA, server and client certificates, and the
TLS contexts that use them (HTTPS with client certificates, never plain HTTP).

`colloidnav keys` writes them to `DIR/metrics/`: `ca.crt` (the CA), `server.crt` and
`server.key` (every metrics endpoint's), `client.crt` and `client.key` (Prometheus's, and the
launcher's scraper's). An endpoint admits only clients whose certificate the CA signed for
client use; a scraper checks the endpoint's certificate against the CA under the one name
`SERVER_NAME`, whatever address it dials. The CA's own key is `DIR/metrics-ca/ca.key`, outside
`metrics/`, which no process reads: copying or mounting `metrics/` never carries it.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import ssl
from pathlib import Path

from colloidnav.common.cliutil import UsageError
from colloidnav.common.wire.keys import _write

METRICS_DIR = "metrics"
"""The sub-folder of a key set with the certificates that endpoints and scrapers read."""
CA_KEY = Path("metrics-ca") / "ca.key"
"""The CA's private key, relative to the key set: only for issuing more certificates."""
CA, SERVER_CERT, SERVER_KEY, CLIENT_CERT, CLIENT_KEY = (
    "ca.crt", "server.crt", "server.key", "client.crt", "client.key")
SERVER_FILES = (CA, SERVER_CERT, SERVER_KEY)
"""What an endpoint reads (`--metrics-tls DIR`)."""
CLIENT_FILES = (CA, CLIENT_CERT, CLIENT_KEY)
"""What a scraper reads (Prometheus's tls_config, the launcher's progress line)."""
SERVER_NAME = "colloidnav-metrics"
"""The name every endpoint's certificate carries and every scraper checks (tls_config's
server_name), so that endpoints found by address (DNS discovery, actors joined by hand)
verify too."""
SERVER_SANS = (SERVER_NAME, "localhost", "replay", "learner", "actor", "evaluator")
"""DNS names in the server certificate: the fixed name, loopback and the service names."""
VALID_DAYS = 825
"""Validity of every certificate; `colloidnav keys metrics --force` makes a new set."""
MODES = {CA: 0o644, SERVER_CERT: 0o644, SERVER_KEY: 0o600, CLIENT_CERT: 0o644,
         CLIENT_KEY: 0o640}
"""File modes: the client key is readable by the key set's group too, which Prometheus (another
user than the services) is given under compose."""


def metrics_dir(keys: Path) -> Path:
    return Path(keys) / METRICS_DIR


def has_metrics_certs(keys: Path) -> bool:
    """Whether the key set in `keys` holds metrics certificates (older sets do not)."""
    folder = metrics_dir(keys)
    return all((folder / name).is_file() for name in (*SERVER_FILES, *CLIENT_FILES))


def check_files(folder: Path, names: tuple[str, ...]) -> dict[str, Path]:
    """name -> path of each file in `folder`; UsageError for one that is missing."""
    folder = Path(folder)
    missing = [n for n in names if not (folder / n).is_file()]
    if missing:
        raise UsageError(f"{folder} lacks {', '.join(missing)} (metrics certificates: make them "
                         "with `colloidnav keys --out DIR`, or `colloidnav keys metrics --out "
                         "DIR` for an existing key set; --metrics-tls DIR/metrics)")
    return {n: folder / n for n in names}


def server_context(folder: Path) -> ssl.SSLContext:
    """An endpoint's TLS context: its certificate, and client certificates required (signed by
    the CA for client use); UsageError where the files are missing or unusable."""
    files = check_files(folder, SERVER_FILES)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    ctx.verify_mode = ssl.CERT_REQUIRED
    _load(ctx, files, SERVER_CERT, SERVER_KEY)
    return ctx


def client_context(folder: Path) -> ssl.SSLContext:
    """A scraper's TLS context: the client certificate, and endpoints checked against the CA
    (connect with server_hostname=SERVER_NAME)."""
    files = check_files(folder, CLIENT_FILES)
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    _load(ctx, files, CLIENT_CERT, CLIENT_KEY)
    return ctx


def _load(ctx: ssl.SSLContext, files: dict[str, Path], cert: str, key: str) -> None:
    try:
        ctx.load_verify_locations(cafile=str(files[CA]))
        ctx.load_cert_chain(certfile=str(files[cert]), keyfile=str(files[key]))
    except (OSError, ssl.SSLError) as exc:
        raise UsageError(f"cannot use the metrics certificates in {files[CA].parent}: "
                         f"{getattr(exc, 'strerror', None) or exc}") from None


def make_metrics_certs(
    keys: Path, *, force: bool = False, owner: tuple[int, int] | None = None
) -> list[Path]:
    """A fresh metrics CA, server and client certificate in the key set `keys`; UsageError
    where it holds them already (unless force) or they cannot be written."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    keys, folder = Path(keys), metrics_dir(keys)
    if not force and any((folder / n).exists() for n in MODES):
        raise UsageError(f"{folder} holds metrics certificates already; pass --force to "
                         "replace them (every endpoint and Prometheus then need the new ones)")
    now = datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=5)
    later = now + datetime.timedelta(days=VALID_DAYS)

    def name(common: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "colloidnav"),
                          x509.NameAttribute(NameOID.COMMON_NAME, common)])

    def issue(subject: str, key: ec.EllipticCurvePrivateKey, extensions: list,
              ca_key: ec.EllipticCurvePrivateKey, issuer: x509.Name) -> x509.Certificate:
        builder = (x509.CertificateBuilder().subject_name(name(subject)).issuer_name(issuer)
                   .public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now).not_valid_after(later)
                   .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                                  critical=False))
        for ext, critical in extensions:
            builder = builder.add_extension(ext, critical=critical)
        return builder.sign(ca_key, hashes.SHA256())

    def usage(*, sign: bool) -> x509.KeyUsage:
        return x509.KeyUsage(digital_signature=not sign, content_commitment=False,
                             key_encipherment=False, data_encipherment=False,
                             key_agreement=False, key_cert_sign=sign, crl_sign=sign,
                             encipher_only=False, decipher_only=False)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = issue("colloidnav metrics CA", ca_key,
               [(x509.BasicConstraints(ca=True, path_length=0), True), (usage(sign=True), True)],
               ca_key, name("colloidnav metrics CA"))
    authority = x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key())
    sans = [x509.DNSName(n) for n in SERVER_SANS] + [
        x509.IPAddress(ipaddress.ip_address(a)) for a in ("127.0.0.1", "::1")]
    leaf = [(x509.BasicConstraints(ca=False, path_length=None), True),
            (usage(sign=False), True), (authority, False)]
    server_key, client_key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(
        ec.SECP256R1())
    server = issue(SERVER_NAME, server_key, [
        *leaf, (x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), False),
        (x509.SubjectAlternativeName(sans), False)], ca_key, ca.subject)
    client = issue("colloidnav-prometheus", client_key, [
        *leaf, (x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), False)],
        ca_key, ca.subject)

    def pem_key(key: ec.EllipticCurvePrivateKey) -> str:
        return key.private_bytes(serialization.Encoding.PEM,
                                 serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption()).decode()

    def pem(cert: x509.Certificate) -> str:
        return cert.public_bytes(serialization.Encoding.PEM).decode()

    texts = {CA: pem(ca), SERVER_CERT: pem(server), SERVER_KEY: pem_key(server_key),
             CLIENT_CERT: pem(client), CLIENT_KEY: pem_key(client_key)}
    try:
        for sub, mode in (((keys / CA_KEY).parent, 0o700), (folder, 0o755)):
            sub.mkdir(parents=True, exist_ok=True, mode=mode)
            if owner is not None:
                os.chown(sub, *owner)
        _write(keys / CA_KEY, pem_key(ca_key), 0o600, owner)
        for file, text in texts.items():
            _write(folder / file, text, MODES[file], owner)
    except OSError as exc:
        raise UsageError(f"cannot write metrics certificates to {folder}: "
                         f"{exc.strerror or exc}") from None
    return [keys / CA_KEY, *(folder / f for f in texts)]
