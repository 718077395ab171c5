"""The server without a browser: tabs share nothing, a closed page ends its run, only the
page's own origin may open a run, and only exported files are served."""

import asyncio
import json
import time
import urllib.error
import urllib.request

import pytest

from conftest import pages

websockets = pytest.importorskip("websockets")


async def _frames(ws, n):
    out = []
    while len(out) < n:
        msg = json.loads(await ws.recv())
        if msg["type"] == "frame":
            out.append(msg)
    return out


def test_tabs_share_nothing_and_a_closed_page_ends_its_run(app_server):
    url = app_server[0]
    ws_url = url.replace("http://", "ws://") + "ws"

    before = pages(url)  # a browser test's page may still be open

    async def two_tabs():
        async with websockets.connect(ws_url) as a, websockets.connect(ws_url) as b:
            await _frames(a, 3)
            await _frames(b, 3)
            assert pages(url) == before + 2
            await a.send(json.dumps({"type": "push", "axis": "pitch", "size_Nm": 0.5}))
            await a.send(json.dumps({"type": "set", "name": "payload_kg", "value": 1.0}))
            fa = await _frames(a, 20)
            fb = await _frames(b, 20)
            assert any(e["text"].startswith("pitch push") for f in fa for e in f["events"])
            assert not any(f["events"] for f in fb)  # b saw no push and no change
        end = time.monotonic() + 10
        while pages(url) != before and time.monotonic() < end:
            await asyncio.sleep(0.1)
        assert pages(url) == before  # both runs ended with their pages

    asyncio.run(two_tabs())


def test_another_origin_cannot_open_a_run(app_server):
    ws_url = app_server[0].replace("http://", "ws://") + "ws"

    async def foreign():
        with pytest.raises(websockets.exceptions.InvalidStatus):
            async with websockets.connect(ws_url, origin="http://evil.example"):
                pass

    asyncio.run(foreign())


@pytest.mark.parametrize("name", ["..%2F..%2Fetc%2Fpasswd", "app.js", "nothing.toml"])
def test_only_exported_files_are_served(app_server, name):
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(app_server[0] + "files/" + name, timeout=5)
    assert info.value.code == 404
