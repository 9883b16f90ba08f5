"""The operator page (/ui) and the API reference (/docs) in headless Chromium (Debian's
package, driven by Playwright) against the real server on loopback, with the shipped
graphs and a default map seeded from the twin as `make run` seeds it: each page loads
with no console error; /ui draws the map's trajectory and lists a query just made.

Screenshots go to ITDNET_SCREENSHOTS (docs/ for the committed ones:
`ITDNET_SCREENSHOTS=docs .venv/bin/python -m pytest web`), else to a temporary folder.
"""

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from itdnet_client import Client, ItdnetError, Scan
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
# As root, in a sandbox with no network: no sandbox, no GPU, none of Chromium's own calls home.
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
FRAMES, STRIDE = 1100, 10  # the twin of KITTI 07: 110 scans
QUERIED = 50  # the twin's scan of KITTI frame 500


def itdnet() -> Path:
    for candidate in (
        os.environ.get("ITDNET_BIN"),
        ROOT / "target/debug/itdnet",
        ROOT / "target/release/itdnet",
    ):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    pytest.fail("no itdnet binary: cargo build (or set ITDNET_BIN)")


def new_key(data: Path, scope: str) -> str:
    """A new API key of `scope` in the server's data folder."""
    return subprocess.run(
        [
            itdnet(),
            "keys",
            "create",
            "--data",
            data,
            "--name",
            f"browser-{scope}",
            "--scope",
            scope,
        ],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A client (with a read key) of a server whose map kitti-07 holds the twin, and the twin's sequence folder."""
    twin = tmp_path_factory.mktemp("twin")
    subprocess.run(
        [itdnet(), "simulate", "--world", "kitti", "--seq", "07"]
        + ["--frames", f"0..{FRAMES}", "--stride", str(STRIDE), "--out", twin],
        check=True,
        capture_output=True,
        cwd=ROOT,  # the real KITTI poses are found from there
    )
    data = tmp_path_factory.mktemp("serve")
    key = new_key(data, "read")
    with open(data / "server.log", "w") as log:
        server = subprocess.Popen(
            [
                itdnet(),
                "serve",
                "--addr",
                "127.0.0.1:0",
                "--data",
                data,
                "--models",
                ROOT / "onnx",
            ]
            + ["--provider", "cpu", "--seed-dataset", twin, "--seed-seq", "07"],
            stdout=subprocess.PIPE,
            stderr=log,
            text=True,
        )
        url = server.stdout.readline().strip().removeprefix("listening on ")
        client = Client(url, key)
        for _ in range(600):
            try:
                client.ready()
                break
            except (ItdnetError, OSError):
                time.sleep(0.5)
        client.data = data  # for a test that needs a write key
        yield client, twin / "sequences" / "07"
        server.terminate()
        server.wait(30)


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.fail("no /usr/bin/chromium: `make system` installs Debian's chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield browser
        browser.close()


def screenshots() -> Path:
    out = Path(os.environ.get("ITDNET_SCREENSHOTS") or os.environ.get("TMPDIR", "/tmp"))
    out.mkdir(parents=True, exist_ok=True)
    return out


def opened(browser, url: str):
    """A page at `url`, and the console errors and uncaught exceptions it reports."""
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors = []
    page.on(
        "console",
        lambda m: (
            m.type == "error" and errors.append(f"console: {m.text} ({m.location})")
        ),
    )
    page.on("pageerror", lambda e: errors.append(f"exception: {e}"))
    page.on("requestfailed", lambda r: errors.append(f"failed: {r.url} {r.failure}"))
    page.goto(url)
    return page, errors


def test_the_operator_page_shows_the_maps_trajectory_and_a_query_just_made(
    served, browser
):
    client, twin = served
    answer = client.query("kitti-07", twin / "velodyne" / f"{QUERIED:06d}.bin", k=3)
    assert answer["match"] and answer["places"][0]["frame_id"] == f"07/{QUERIED:06d}", (
        answer
    )

    page, errors = opened(browser, f"{client.url}/ui")
    page.fill("#key", client.key)
    page.click("#key-form button")
    page.wait_for_selector(
        f'body[data-trajectory-points="{FRAMES // STRIDE}"]', timeout=30_000
    )
    page.wait_for_selector('body[data-recent="1"]', timeout=30_000)
    assert page.inner_text("#maps tbody").split()[:2] == [
        "kitti-07",
        str(FRAMES // STRIDE),
    ]
    row = page.inner_text("#recent tbody tr")
    assert (
        "kitti-07" in row and "match" in row and answer["places"][0]["frame_id"] in row
    ), row
    assert "hdl64" in page.inner_text("#graphs")
    # More answers across the page's 5 s samples, for the charts.
    for n in (20, 80, 100):
        client.query("kitti-07", twin / "velodyne" / f"{n:06d}.bin")
        page.wait_for_timeout(2500)
    page.wait_for_selector('body[data-recent="4"]', timeout=30_000)
    page.screenshot(path=screenshots() / "ui.png", full_page=True)
    assert page.is_hidden("#error"), page.inner_text("#error")
    assert errors == []


def test_the_trajectory_of_a_map_of_200k_places_is_drawn(served, browser):
    client, _ = served
    page, errors = opened(browser, f"{client.url}/ui")
    drawn = page.evaluate(
        "() => { draw(Array.from({length: 200000}, (_, i) => [i, Math.sin(i)]), []);"
        " return document.body.dataset.trajectoryPoints; }"
    )
    assert drawn == "200000"
    assert errors == []


def test_the_api_reference_renders_the_contract(served, browser):
    client, _ = served
    page, errors = opened(browser, f"{client.url}/docs")
    page.wait_for_selector("text=Where a scan was taken", timeout=30_000)
    assert page.get_by_text("/v1/maps/{id}/query", exact=True).count() > 0
    page.screenshot(path=screenshots() / "api-reference.png")
    assert errors == []


def test_a_map_that_grows_is_read_from_past_its_last_scan(served, browser):
    client, twin = served
    page, errors = opened(browser, f"{client.url}/ui")
    listed = []
    page.on("request", lambda r: "/scans" in r.url and listed.append(r.url))
    page.fill("#key", client.key)
    page.click("#key-form button")
    scans = client.map("kitti-07")["scans"]
    page.wait_for_selector(f'body[data-trajectory-points="{scans}"]', timeout=30_000)
    first = len(listed)
    writer = Client(client.url, new_key(client.data, "write"))
    pose = np.eye(4)
    pose[:3, 3] = [5000.0, 5000.0, 0.0]
    writer.upload(
        "kitti-07", Scan("grown/000000", pose, twin / "velodyne" / "000000.bin")
    )
    page.wait_for_selector(
        f'body[data-trajectory-points="{scans + 1}"]', timeout=30_000
    )
    later = listed[first:]
    assert later and all("after=" in url for url in later), later
    assert errors == []
