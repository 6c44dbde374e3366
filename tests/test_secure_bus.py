"""The shipped secure router configuration (docker/secure/router.json5), opened for real on
loopback with TLS certificates made for the test: only the estimator's user may publish
torque-limit commands, a client with another user is refused by the access control, and a
client without a password cannot join at all."""

import datetime
import ipaddress
import json
import re
import threading
import time
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from services import bus
from services.bus.sessions import free_port

SECURE = Path(__file__).resolve().parents[1] / "docker" / "secure"
USERS = {"acquire": "a-pw", "estimator": "e-pw", "api": "r-pw", "dashboard": "d-pw"}


def _cert(subject, issuer_name, key, issuer_key, ca=False):
    now = datetime.datetime.now(datetime.UTC)
    b = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
        .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer_name)]))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
    )
    if not ca:
        b = b.add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
    return b.sign(issuer_key, hashes.SHA256())


def write_pki(folder: Path) -> dict[str, str]:
    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = _cert("adhesion test CA", "adhesion test CA", ca_key, ca_key, ca=True)
    cert = _cert("localhost", "adhesion test CA", key, ca_key)
    files = {
        "ca-cert.pem": ca.public_bytes(serialization.Encoding.PEM),
        "router-cert.pem": cert.public_bytes(serialization.Encoding.PEM),
        "router-key.pem": key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        ),
        "users.txt": "".join(f"{u}:{p}\n" for u, p in USERS.items()).encode(),
    }
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return {name: str(folder / name) for name in files}


def shipped(name: str, folder: Path, endpoint: str) -> str:
    """A shipped config with the mounted paths pointed at the test's files and loopback endpoints."""
    text = (SECURE / name).read_text().replace("/etc/adhesion/", f"{folder}/")
    text = re.sub(r'"tls/[^"]+"', json.dumps(endpoint), text)
    return text


def client(folder, endpoint, user=None, password=None):
    conf = zenoh.Config.from_json5(shipped("client.json5", folder, endpoint))
    if user is None:
        conf.insert_json5("transport/auth/usrpwd", "{}")
    else:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    conf.insert_json5("connect/timeout_ms", "3000")
    return zenoh.open(conf)


@pytest.fixture
def secure_router(tmp_path):
    write_pki(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh.Config.from_json5(shipped("router.json5", tmp_path, endpoint)))
    try:
        yield tmp_path, endpoint
    finally:
        router.close()


def command(limit):
    return bus.encode_message(
        "command", "rig", "axle1", 0, t=1.0, torque_limit=limit, status="estimate", issuer="estimator"
    )


def test_only_the_estimator_may_command(secure_router):
    folder, endpoint = secure_router
    received, samples = [], []
    lock = threading.Lock()
    key = bus.key("rig", "axle1", "command")
    with client(folder, endpoint, "acquire", USERS["acquire"]) as acq:
        acq.declare_subscriber(key, lambda s: received.append(bus.decode_message(s.payload.to_bytes())["torque_limit"]))
        with client(folder, endpoint, "api", USERS["api"]) as reader:
            reader.declare_subscriber(
                "adhesion/**", lambda s: (lock.acquire(), samples.append(str(s.key_expr)), lock.release())
            )
            with client(folder, endpoint, "estimator", USERS["estimator"]) as est:
                time.sleep(0.5)
                for _ in range(5):
                    reader.put(key, command(99.0))  # the reader forges a command, issuer and all
                    est.put(key, command(2.0))
                    acq.put(bus.key("rig", "axle1", "samples"), b"x")
                    time.sleep(0.05)
                deadline = time.monotonic() + 5
                while len(received) < 5 and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.3)  # anything forged would have arrived by now
    assert received == [2.0] * 5  # the estimator's five, none of the reader's five
    assert "adhesion/rig/axle1/samples" in samples  # readers still see the bus


def test_unauthenticated_client_cannot_join(secure_router):
    folder, endpoint = secure_router
    with pytest.raises(zenoh.ZError):
        client(folder, endpoint, "estimator", "wrong-password")
    with pytest.raises(zenoh.ZError):
        client(folder, endpoint)
