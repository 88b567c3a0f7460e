"""Headless Chromium for the tests: open a page, let its scripts run, read what a check script wrote into it,
and take a screenshot.

`inspect_page` injects an error trap at the top of a copy of the page and a check script at its end; the check
script writes its findings as JSON into `<pre id="browser-check">`, which `--dump-dom` prints.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
INSTALL = "apt-get install -y chromium"

ERROR_TRAP = """<script>
window.__errors = [];
window.addEventListener("error", e => window.__errors.push(String(e.message)));
window.addEventListener("unhandledrejection", e => window.__errors.push(String(e.reason)));
console.error = (...args) => window.__errors.push(args.map(String).join(" "));
</script>"""


def binary() -> str | None:
    """Path of the chromium executable, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def run(url: str, extra: list[str], timeout: float = 240.0) -> str:
    """Run headless Chromium on url with a fresh profile; returns its standard output."""
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        proc = subprocess.run([binary(), *FLAGS, f"--user-data-dir={profile}", *extra, url],
                              capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"chromium exited with {proc.returncode}: {proc.stderr[-2000:]}")
    return proc.stdout


def with_check(page: Path, check_js: str, out: Path) -> Path:
    """A copy of page at out with ERROR_TRAP first in its head and check_js (which sets `window.__check`) run
    after load, its result written as JSON into <pre id="browser-check">."""
    text = page.read_text(encoding="utf-8")
    text = text.replace("<head>", "<head>" + ERROR_TRAP, 1)
    runner = f"""<script>
window.addEventListener("load", async () => {{
  let result;
  try {{ result = await (async () => {{ {check_js} }})(); }}
  catch (e) {{ result = {{exception: String(e)}}; }}
  const pre = document.createElement("pre");
  pre.id = "browser-check";
  pre.textContent = JSON.stringify({{result, errors: window.__errors}});
  document.body.appendChild(pre);
}});
</script>"""
    out.write_text(text.replace("</body>", runner + "</body>", 1), encoding="utf-8")
    return out


def inspect_page(page: Path, check_js: str, work: Path, budget_ms: int = 60000) -> dict:
    """Open a copy of page, run check_js (an async function body returning a JSON-able value) after load, and
    return {"result": ..., "errors": [console errors and uncaught exceptions]}."""
    checked = with_check(page, check_js, work / f"checked_{page.name}")
    dom = run(checked.as_uri(), [f"--virtual-time-budget={budget_ms}", "--dump-dom"])
    found = re.search(r'<pre id="browser-check">(.*?)</pre>', dom, re.S)
    if not found:
        raise RuntimeError("the check script wrote nothing: the page did not finish loading")
    return json.loads(found.group(1).replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&"))


def screenshot(url: str, out: Path, size: tuple[int, int] = (1200, 900), budget_ms: int = 60000) -> Path:
    """PNG of the page at url (a '#anchor' scrolls to it) after its scripts ran."""
    run(url, [f"--virtual-time-budget={budget_ms}", f"--window-size={size[0]},{size[1]}", f"--screenshot={out}"])
    return out
