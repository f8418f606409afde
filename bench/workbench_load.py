"""The workbench page's load time in a real browser: headless Debian chromium (Playwright) against
a real ``nrp serve`` on loopback.

Run: .venv/bin/python bench/workbench_load.py [--rounds 5]      (about 1 min)

Each round opens a new browser context (empty cache) with the API token in the tab's
sessionStorage and loads ``/``: printed are the Navigation Timing figures of that cold load
(first byte, DOMContentLoaded, load event), the time until the page is usable (step 1's list
of bundled demonstrations filled from the API) and until its plotting library is ready (plotly,
loaded after the first step is on screen), then the same for a reload in that context
(cached assets), and the time from choosing a bundled demonstration to its drawn timeline. Medians
over the rounds, with the cold/warm ratio measured in the same run; the bytes the cold load moved.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from nrp.api.server import ServerProcess

CHROMIUM = os.environ.get("NRP_CHROMIUM", "/usr/bin/chromium")
TOKEN = "bench-token"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
READY = "document.querySelectorAll('#example-select option').length > 1"
TIMING = """() => {
  const n = performance.getEntriesByType('navigation')[0];
  const bytes = performance.getEntriesByType('resource')
    .reduce((s, r) => s + (r.transferSize || 0), n.transferSize || 0);
  return {first_byte: n.responseStart, dom: n.domContentLoadedEventEnd, load: n.loadEventEnd, bytes};
}"""


def load(page, url: str, reload: bool = False) -> dict[str, float]:
    """One load of the page: Navigation Timing (ms from navigation start) and when it was usable."""
    t0 = time.perf_counter()
    if reload:
        page.reload(wait_until="load")
    else:
        page.goto(url, wait_until="load")
    page.wait_for_function(READY, timeout=60_000)
    usable = (time.perf_counter() - t0) * 1000
    page.wait_for_function("window.Plotly !== undefined", timeout=60_000)
    plots = (time.perf_counter() - t0) * 1000
    figures = page.evaluate(TIMING)
    return {**figures, "usable": usable, "plots": plots}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    if not Path(CHROMIUM).exists():
        print(f"no browser: {CHROMIUM} is not installed (scripts/install.sh installs Debian's chromium)")
        return 1
    from playwright.sync_api import sync_playwright

    data = Path(tempfile.mkdtemp(prefix="nrp-bench-workbench-"))
    cold, warm, demo = [], [], []
    try:
        with ServerProcess(data, workers=1, token=TOKEN) as server, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            for _ in range(args.rounds):
                context = browser.new_context(viewport={"width": 1366, "height": 900})
                context.add_init_script(f"sessionStorage.setItem('nrp.workbench.token', '{TOKEN}')")
                page = context.new_page()
                cold.append(load(page, server.url + "/"))
                warm.append(load(page, server.url + "/", reload=True))
                t0 = time.perf_counter()
                page.select_option("#example-select", "hang_healingsalve_00")
                page.click("#example-use")
                page.wait_for_selector("#timeline-plot .main-svg", timeout=60_000)
                page.wait_for_selector("#poses-3d .main-svg", timeout=60_000)
                demo.append((time.perf_counter() - t0) * 1000)
                context.close()
            browser.close()
    finally:
        shutil.rmtree(data, ignore_errors=True)

    def med(rows, key):
        return statistics.median(r[key] for r in rows)

    print(f"workbench page load, median of {args.rounds} rounds (ms; headless chromium, loopback, "
          f"{os.cpu_count()} cores)")
    print(f"{'':<26}{'first byte':>11}{'DOM ready':>11}{'load':>9}{'usable':>9}{'plots ready':>13}")
    for name, rows in (("cold (empty cache)", cold), ("warm (reload, cached)", warm)):
        print(f"{name:<26}{med(rows, 'first_byte'):>11.0f}{med(rows, 'dom'):>11.0f}{med(rows, 'load'):>9.0f}"
              f"{med(rows, 'usable'):>9.0f}{med(rows, 'plots'):>13.0f}")
    print(f"cold/warm ratio of 'usable': {med(cold, 'usable') / med(warm, 'usable'):.2f}")
    print(f"bytes moved by a cold load: {med(cold, 'bytes') / 1e6:.2f} MB; "
          f"by a warm one: {med(warm, 'bytes') / 1e6:.2f} MB")
    print(f"bundled demo chosen -> timeline and 3D poses drawn: {statistics.median(demo):.0f} ms "
          f"(min {min(demo):.0f}, max {max(demo):.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
