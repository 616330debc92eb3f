"""Transport security of the bus: Zenoh TLS with mutual certificates (``[bus] tls``).

A run's TLS folder (``bus.tls_dir``; ``gridmpc launch --tls`` makes a fresh one in ``<out>/tls``,
``gridmpc certs`` for docker-compose) holds ``ca.pem`` (the run's own certificate authority) and,
for every process P, ``P.pem`` (its certificate, CN = P, signed by that CA, valid for 127.0.0.1 and
localhost and the extra names given) and ``P.key`` (its private key, mode 0600). The CA's private
key is used once to sign and deleted: nobody can issue another certificate of the run.

Every link is then ``tls/``, each side checks the other's certificate against ``ca.pem``
(``enable_mtls``: a peer or client without a certificate of the run cannot complete the handshake,
so it can neither read nor publish anything), and the server's name is checked on connect. This is
the transport layer; the application layer's signatures (``bus_schemas/auth.py``) are checked on
top, whoever got onto the bus.

Certificates are made with the ``openssl`` command (Debian package openssl, present on nearly every
Linux system) rather than a Python package: it runs a few times per run, off every hot path, and
adds no runtime dependency. EC P-256 keys, SHA-256 signatures, valid for ``days`` (default 30).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from plant.errors import SettingsError

__all__ = ["make_certs", "tls_link_config", "check_tls_dir", "openssl_available"]

CA = "ca.pem"


def openssl_available() -> bool:
    return shutil.which("openssl") is not None


def _openssl(*args: str, cwd: Path) -> None:
    try:
        p = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    except FileNotFoundError:
        raise SettingsError("bus tls needs the openssl command to make the run's certificates "
                            "(Debian: apt-get install openssl), or a folder of certificates (bus.tls_dir)") from None
    except subprocess.TimeoutExpired:
        raise SettingsError(f"openssl {args[0]} did not finish within 60 s") from None
    if p.returncode != 0:
        last = (p.stderr.strip().splitlines() or ["?"])[-1]
        raise SettingsError(f"openssl {args[0]} failed: {last}")


def make_certs(folder: str | os.PathLike, names, hosts=(), days: int = 30) -> Path:
    """A fresh CA and one certificate and key per process name in ``folder`` (created 0700; keys 0600).

    ``hosts``: extra DNS names every certificate is valid for (docker-compose: the router's service
    name). Returns the folder. SettingsError if openssl is missing or fails."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    alt = ",".join(["IP:127.0.0.1", "DNS:localhost"] + [f"DNS:{h}" for h in hosts])
    old = os.umask(0o077)
    try:
        with tempfile.TemporaryDirectory(dir=d, prefix=".ca-") as work:
            w = Path(work)
            _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                     "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days), "-subj", "/CN=gridmpc run CA",
                     "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign",
                     cwd=w)
            (w / "ext.cnf").write_text(f"subjectAltName={alt}\nbasicConstraints=critical,CA:FALSE\n"
                                       "keyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
            for n in names:
                _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                         "-keyout", f"{n}.key", "-out", f"{n}.csr", "-subj", f"/CN={n}", cwd=w)
                _openssl("x509", "-req", "-in", f"{n}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-set_serial",
                         str(int.from_bytes(os.urandom(8), "big")), "-days", str(days), "-sha256",
                         "-extfile", "ext.cnf", "-out", f"{n}.pem", cwd=w)
                for suffix in (".key", ".pem"):
                    os.replace(w / f"{n}{suffix}", d / f"{n}{suffix}")
                os.chmod(d / f"{n}.key", 0o600)
                os.chmod(d / f"{n}.pem", 0o644)
            os.replace(w / "ca.pem", d / CA)
            os.chmod(d / CA, 0o644)
            # the CA's key goes with the temporary folder: no further certificate of this run
    finally:
        os.umask(old)
    return d


def check_tls_dir(folder: str | os.PathLike, me: str) -> tuple[Path, Path, Path]:
    """(ca.pem, me.pem, me.key) of a TLS folder; SettingsError naming what is missing or readable by others."""
    d = Path(folder)
    ca, cert, key = d / CA, d / f"{me}.pem", d / f"{me}.key"
    for p in (ca, cert, key):
        if not p.is_file():
            raise SettingsError(f"bus tls: {p} is missing (make the run's certificates with `gridmpc certs "
                                f"--out {d}` or `gridmpc launch --tls`)")
    try:
        mode = key.stat().st_mode
        with open(key, "rb"):
            pass
    except OSError as exc:
        raise SettingsError(f"bus tls: {key} cannot be read: {exc}") from None
    if mode & 0o077:
        raise SettingsError(f"bus tls: private key {key} is readable by others (mode {mode & 0o777:o}); it must be 0600")
    return ca, cert, key


def tls_link_config(folder: str | os.PathLike, me: str) -> dict:
    """Zenoh's ``transport/link/tls`` section for process ``me``: its certificate on both sides of
    every link (listening and connecting), the run's CA as the only root, mutual authentication."""
    ca, cert, key = check_tls_dir(folder, me)
    return {"root_ca_certificate": str(ca.resolve()),
            "listen_certificate": str(cert.resolve()), "listen_private_key": str(key.resolve()),
            "connect_certificate": str(cert.resolve()), "connect_private_key": str(key.resolve()),
            "enable_mtls": True, "verify_name_on_connect": True}
