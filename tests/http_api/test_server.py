"""The app on a real TCP socket on 127.0.0.1, through a real HTTP client session."""

from __future__ import annotations

import aiohttp
from aiohttp import web

from snapd.config import load_settings
from snapd.http import make_app
from tests.http_api.fake_service import FakeService


async def test_a_real_server_answers_and_shuts_down_cleanly() -> None:
    service = FakeService()
    settings = load_settings(None, env={}, overrides={"http.listen": "127.0.0.1:0", "http.api_token": "tok"})
    runner = web.AppRunner(make_app(service, settings), shutdown_timeout=5.0)
    await runner.setup()
    site = web.TCPSite(runner, settings.http.host, settings.http.port)
    await site.start()
    try:
        (host, port) = runner.addresses[0][:2]
        assert host == "127.0.0.1"
        base = f"http://127.0.0.1:{port}"
        async with aiohttp.ClientSession() as session:
            async with session.get(f"{base}/api/v1/health") as answer:
                assert (answer.status, (await answer.json())["link"]) == (200, "up")
            async with session.post(f"{base}/api/v1/rounds", json={"polls": 2}) as answer:
                assert answer.status == 401
            headers = {"Authorization": "Bearer tok"}
            async with session.post(f"{base}/api/v1/rounds", json={"polls": 2}, headers=headers) as answer:
                assert (answer.status, (await answer.json())["state"]) == (202, "running")
            # An open event stream must not keep the server from shutting down.
            stream = await session.get(f"{base}/api/v1/events")
            assert stream.status == 200
            boot = service.hub.boot.encode()
            assert await stream.content.readline() == b"retry: 2000\n"
            assert await stream.content.readline() == b": boot %s, after %s-1\n" % (boot, boot)
            await runner.cleanup()
            assert (await stream.content.read()).strip() == b""  # EOF: the server ended it
            stream.close()
    finally:
        await runner.cleanup()
