"""The TLS deployment configs work: mutual TLS, and the ACL limits what remote clients see.

Runs the router of ``deploy/zenoh/tls-router.json5`` and clients of ``tls-client.json5`` on
loopback with throw-away certificates made by ``openssl`` (skipped without it).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from services.common.transport import free_port

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")


def _certs(d: Path) -> None:
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2", "-subj", "/CN=aemot-ca",
        "-keyout", "ca.key", "-out", "ca.pem")
    for cn in ("router", "aemot-viewer", "aemot-worker"):
        run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-subj", f"/CN={cn}", "-keyout", f"{cn}.key",
            "-out", f"{cn}.csr", "-addext", "subjectAltName=DNS:localhost")
        run("x509", "-req", "-in", f"{cn}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-days", "2", "-copy_extensions", "copy", "-out", f"{cn}.pem")


def _load(name: str, repl: dict[str, str]) -> zenoh.Config:
    text = (DEPLOY / name).read_text()
    for a, b in repl.items():
        text = text.replace(a, b)
    return zenoh.Config.from_json5(text)


@pytest.mark.timeout(60)
def test_mtls_and_acl(tmp_path: Path) -> None:
    _certs(tmp_path)
    tcp, tls = free_port(), free_port()
    ca = str(tmp_path / "ca.pem")
    router = zenoh.open(_load("tls-router.json5", {
        "tls/0.0.0.0:7448": f"tls/127.0.0.1:{tls}", "tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{tcp}",
        "/etc/aemot/tls/router.pem": str(tmp_path / "router.pem"),
        "/etc/aemot/tls/router.key": str(tmp_path / "router.key"), "/etc/aemot/tls/ca.pem": ca}))
    lc = zenoh.Config()
    lc.insert_json5("mode", '"peer"')
    lc.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{tcp}"]))
    lc.insert_json5("listen/endpoints", "[]")
    lc.insert_json5("scouting/multicast/enabled", "false")
    local = zenoh.open(lc)
    seen_local: list[bytes] = []
    lsub = local.declare_subscriber("aemot/v1/lab/cam0/events",
                                    lambda s: seen_local.append(s.payload.to_bytes()))
    got: dict[str, dict[str, int]] = {}
    try:
        for who in ("aemot-viewer", "aemot-worker"):
            client = zenoh.open(_load("tls-client.json5", {
                "tls/EDGE_HOST:7448": f"tls/localhost:{tls}",
                "/etc/aemot/tls/client.pem": str(tmp_path / f"{who}.pem"),
                "/etc/aemot/tls/client.key": str(tmp_path / f"{who}.key"),
                "/etc/aemot/tls/ca.pem": ca}))
            n = {"tracks": 0, "events": 0}
            subs = [client.declare_subscriber(f"aemot/v1/lab/cam0/{k}",
                                              lambda s, k=k, n=n: n.__setitem__(k, n[k] + 1))
                    for k in ("tracks", "events")]
            time.sleep(1.0)
            for _ in range(5):
                local.put("aemot/v1/lab/cam0/tracks", b"t")
                local.put("aemot/v1/lab/cam0/events", b"e")
                time.sleep(0.02)
            time.sleep(0.5)
            got[who] = dict(n)
            for s in subs:
                s.undeclare()
            client.close()
        # a client without a certificate cannot connect at all
        bare = zenoh.Config.from_json5(
            f'{{mode: "client", connect: {{endpoints: ["tls/localhost:{tls}"], timeout_ms: 1500}},'
            f' scouting: {{multicast: {{enabled: false}}}},'
            f' transport: {{link: {{tls: {{root_ca_certificate: "{ca}"}}}}}}}}')
        with pytest.raises(Exception):  # noqa: B017 - zenoh raises ZError
            zenoh.open(bare).close()
    finally:
        lsub.undeclare()
        local.close()
        router.close()
    assert got["aemot-viewer"] == {"tracks": 5, "events": 0}  # tracks yes, raw events no
    assert got["aemot-worker"] == {"tracks": 0, "events": 0}  # workers only serve classify
    assert seen_local == [b"e"] * 10
