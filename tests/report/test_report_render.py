"""The report renders in a real browser: headless Chromium loads every figure (offline)."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest
from report_helpers import make_run_dir

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
pytest.importorskip("matplotlib")
pytest.importorskip("sklearn")
from s2i.report import write_report  # noqa: E402

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run",
         "--disable-extensions", "--disable-dev-shm-usage", "--virtual-time-budget=15000"]
# Appended to a copy of the page: after load, record every image's decoded size in the DOM.
PROBE = """<script>window.addEventListener('load', () => {
  const sizes = [...document.images].map(i => [i.naturalWidth, i.naturalHeight, i.complete]);
  const pre = document.createElement('pre'); pre.id = 'probe'; pre.textContent = JSON.stringify(sizes);
  document.body.appendChild(pre); });</script>"""


def _chromium(args: list[str], home: Path) -> subprocess.CompletedProcess:
    # A private profile folder: no state shared with other runs, nothing written elsewhere.
    return subprocess.run([str(CHROMIUM), *FLAGS, f"--user-data-dir={home}", *args],
                          capture_output=True, text=True, timeout=180)


def test_every_figure_loads_in_chromium(tmp_path):
    html = write_report(make_run_dir(tmp_path))
    probe = html.with_name("probe.html")
    probe.write_text(html.read_text().replace("</body>", PROBE + "</body>"))
    dom = _chromium(["--dump-dom", probe.as_uri()], tmp_path / "profile").stdout
    match = re.search(r'<pre id="probe">(.*?)</pre>', dom)
    assert match, f"page did not finish loading in Chromium:\n{dom[:500]}"
    sizes = json.loads(match.group(1))
    assert len(sizes) >= 3  # timeline, paths, t-SNE
    assert all(w > 0 and h > 0 and done for w, h, done in sizes), sizes
    shot = tmp_path / "report.png"
    _chromium([f"--screenshot={shot}", "--window-size=1200,2000", html.as_uri()], tmp_path / "profile")
    assert shot.is_file() and shot.stat().st_size > 10_000
