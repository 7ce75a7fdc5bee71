"""Headless Chromium driven over the DevTools protocol, for tests of the Meshcat pages.

Chromium listens for DevTools on 127.0.0.1 only; ``websocket-client`` speaks the protocol.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

# Paths present in Meshcat's scene tree, checked from the page itself (SceneNode.find would
# create missing nodes, so walk the children).
SCENE_PATHS_JS = """
(() => {
  const has = (path) => {
    let node = viewer.scene_tree;
    for (const name of path.split('/').filter(s => s)) {
      if (!(name in node.children)) return false;
      node = node.children[name];
    }
    return true;
  };
  const children = (path) => {
    let node = viewer.scene_tree;
    for (const name of path.split('/').filter(s => s)) {
      if (!(name in node.children)) return [];
      node = node.children[name];
    }
    return Object.keys(node.children);
  };
  return JSON.stringify({has: PATHS.map(has), contacts: children('drake/estimate/contacts')});
})()
"""


def chromium_or_skip() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("Debian's chromium is not installed (.ci/run installs it: "
                    "apt-get install chromium)")
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Browser:
    """One headless Chromium with one page."""

    def __init__(self, width: int = 1000, height: int = 750):
        import websocket

        # Chromium's helper processes may still write to the profile as it goes away.
        self._profile = tempfile.TemporaryDirectory(prefix="drake_inhand_chromium_",
                                                    ignore_cleanup_errors=True)
        self.port = _free_port()
        self._process = subprocess.Popen(
            [chromium_or_skip(), "--headless", "--no-sandbox", "--disable-gpu",
             "--enable-unsafe-swiftshader", "--use-gl=swiftshader", "--no-first-run",
             "--disable-background-networking", f"--user-data-dir={self._profile.name}",
             f"--window-size={width},{height}", "--remote-debugging-address=127.0.0.1",
             f"--remote-debugging-port={self.port}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list") as r:
                    pages = [p for p in json.load(r) if p["type"] == "page"]
                if pages:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.close()
                raise RuntimeError("chromium did not open its DevTools port within 60 s")
            time.sleep(0.2)
        self._socket = websocket.create_connection(pages[0]["webSocketDebuggerUrl"],
                                                   timeout=120)
        self._id = 0

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self._socket.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            message = json.loads(self._socket.recv())
            if message.get("id") == self._id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message["result"]

    def open(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page script failed: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 60.0):
        """Evaluates ``expression`` until it is truthy; returns its value."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                value = self.evaluate(expression)
            except RuntimeError:
                value = None
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"the page never satisfied: {expression}")
            time.sleep(0.25)

    def scene(self, paths: list[str]) -> dict:
        """Which of ``paths`` the page's Meshcat scene tree has, and the contact layers."""
        return json.loads(self.evaluate(SCENE_PATHS_JS.replace("PATHS", json.dumps(paths))))

    def screenshot(self, path: Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        try:
            self._socket.close()
        except AttributeError:
            pass
        # The whole process group: the browser and its renderer and GPU helpers.
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self._process.pid, signal.SIGTERM)
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._process.pid, signal.SIGKILL)
            self._process.wait(timeout=10)
        self._profile.cleanup()
