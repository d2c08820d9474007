"""zenoh command sources restricted with zenoh's own mutual TLS, on loopback with generated certificates: a
publisher whose certificate the CA signed reaches the adapter; one without a client certificate, or with a
certificate from another CA, is refused in the handshake and nothing it publishes arrives."""

from __future__ import annotations

import asyncio
import socket
import uuid

import pytest

from bci_adapters.registry import open_adapter
from bci_adapters.zenoh_adapter import CommandPublisher, ZenohTls
from gcs.core.errors import UserError
from gcs.core.types import Intent
from tests.support.ports import free_port

pytestmark = pytest.mark.needs("zenoh")


def _publish(key: str, endpoint: str, tls: ZenohTls, label: str, n: int, period_s: float = 0.1) -> int:
    """A publisher session (in a worker thread: zenoh's API blocks) that sends `n` commands, then closes;
    returns 1 if it ever saw the adapter's subscriber (its session got through the TLS handshake), else 0."""
    import time

    with CommandPublisher(key, connect=[endpoint], tls=tls) as pub:
        matched = pub.wait_for_subscriber(3.0)
        for _ in range(n):
            pub.publish(label, 0.9)
            time.sleep(period_s)
        time.sleep(0.3)
        return int(matched)


async def test_only_a_publisher_with_a_certificate_from_the_ca_reaches_the_adapter(tmp_path):
    from tests.support.certs import TestCA

    ca = TestCA(tmp_path / "ca")
    gcs, decoder = ca.issue("gcs"), ca.issue("decoder")
    rogue_ca = TestCA(tmp_path / "rogue")
    rogue = rogue_ca.issue("rogue")
    port = free_port(socket.SOCK_STREAM)
    endpoint = f"tls/localhost:{port}"
    key = f"brainpilot/test/{uuid.uuid4().hex[:10]}/bci"
    spec = f"zenoh:{key},listen={endpoint},tls_ca={ca.files.cert},tls_cert={gcs.cert},tls_key={gcs.key}"
    async with open_adapter(spec) as zen:
        got: list = []

        async def pump():
            async for cmd in zen.commands():
                got.append(cmd.intent)

        task = asyncio.create_task(pump())
        try:
            # no client certificate (it trusts the CA, but presents nothing): refused
            bare = ZenohTls(str(ca.files.cert))
            matched = await asyncio.to_thread(_publish, key, endpoint, bare, "right", 10)
            assert matched == 0 and got == []
            # a certificate from another CA: refused
            other = ZenohTls(str(ca.files.cert), str(rogue.cert), str(rogue.key))
            matched = await asyncio.to_thread(_publish, key, endpoint, other, "up", 10)
            assert matched == 0 and got == []
            # the decoder's certificate, signed by the CA: its commands arrive
            good = ZenohTls(str(ca.files.cert), str(decoder.cert), str(decoder.key))
            matched = await asyncio.to_thread(_publish, key, endpoint, good, "left", 10)
            await asyncio.sleep(0.3)
        finally:
            task.cancel()
    assert matched == 1
    assert got and set(got) == {Intent.LEFT}, got


@pytest.mark.parametrize(
    "extra,needle",
    [
        (",listen=tls/localhost:7448", "needs tls_ca"),
        (",listen=tcp/127.0.0.1:7448,tls_ca={ca}", "must be tls/"),
        (",listen=tls/localhost:7448,tls_ca={ca},tls_cert={ca}", "go together"),
        (",listen=tls/localhost:7448,tls_ca=/nonexistent/ca.pem", "no such file"),
    ],
)
def test_tls_spec_mistakes_are_one_line_naming_the_option(tmp_path, extra, needle):
    ca = tmp_path / "ca.pem"
    ca.write_text("not checked here")
    with pytest.raises(UserError, match=needle):
        open_adapter("zenoh:brainpilot/bci" + extra.format(ca=ca))
