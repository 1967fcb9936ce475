"""The viewer end to end in headless Chromium: Debian's /usr/bin/chromium driven by
Playwright (its own browser download cannot work on these machines; .ci/run installs the
chromium package). A short simulated pinpoint session goes through the real pipeline; the
test loads the page, clicks targets on the map and in the list, checks the details against
targets.csv and the fit image, and saves a screenshot.

Skipped, with the reason, where /usr/bin/chromium or the playwright package is missing."""

from __future__ import annotations

import math
import os
import shutil
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

CHROMIUM = Path("/usr/bin/chromium")
#: Flags that work on these machines (no sandbox as root; no background connections, which
#: the closed network refuses).
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: Copy the screenshot here too when set (docs/img/viewer.png is made this way).
SCREENSHOT_ENV = "SWEEPMAP_VIEWER_SCREENSHOT"

if not CHROMIUM.is_file():
    pytest.skip(
        f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium; .ci/run "
        "does) to run the viewer's browser test",
        allow_module_level=True,
    )
sync_api = pytest.importorskip(
    "playwright.sync_api",
    reason="the playwright package is not installed (pip install -e '.[dev]')",
)


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 14 s pinpoint session through the whole pipeline (a few targets, markers, maps)."""
    from sweepmap.pipeline import process
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate_to

    root = tmp_path_factory.mktemp("viewer-browser")
    simulate_to(load_scenario("pinpoint", seed=1, duration_s=14), root / "session")
    result = process(root / "session", root / "results")
    assert not result.failed, result.stages
    # one more dig-list row, a cannot-analyse target 0.3 m north of the maps (a fit can put a
    # target beyond the swept strip): the page must still draw it on the map
    path = root / "results" / "targets.csv"
    dig = pd.read_csv(path, dtype={"target_id": str})
    extra = dig.iloc[[-1]].copy()
    extra["target_id"], extra["rank"] = "T99", int(dig["rank"].max()) + 1
    extra["northing"] = float(dig["northing"].max()) + 0.3
    extra["category"] = "cannot-analyse"
    for col in extra.columns:
        if col.startswith(("polarizability", "principal")):
            extra[col] = np.nan
    pd.concat([dig, extra]).to_csv(path, index=False)
    return root / "results"


@pytest.fixture(scope="module")
def base_url(results_dir: Path) -> Iterator[str]:
    from sweepmap.viewer import make_server

    server = make_server(results_dir, port=0, quiet=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server.url
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def page(base_url: str) -> Iterator[Any]:
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        context = browser.new_context(viewport={"width": 1400, "height": 1000})
        pg = context.new_page()
        pg.set_default_timeout(60_000)  # the first fit reads the session
        requests: list[str] = []
        errors: list[str] = []
        pg.on("request", lambda r: requests.append(r.url))
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        pg.goto(base_url)
        pg.wait_for_selector("body[data-ready]")
        pg.requests = requests  # type: ignore[attr-defined]
        pg.errors = errors  # type: ignore[attr-defined]
        yield pg
        browser.close()


def _targets(results_dir: Path) -> pd.DataFrame:
    return pd.read_csv(results_dir / "targets.csv", dtype={"target_id": str}).sort_values("rank")


def _field(pg: Any, name: str) -> Any:
    return pg.locator(f'#details dd[data-field="{name}"]')


def _check_details(pg: Any, row: pd.Series) -> None:
    tid = str(row["target_id"])
    pg.wait_for_selector(f'#details[data-target-id="{tid}"]')
    assert _field(pg, "target_id").inner_text() == tid
    assert _field(pg, "category").inner_text() == row["category"]
    assert _field(pg, "rank").inner_text() == str(int(row["rank"]))
    shown = _field(pg, "p_threat").get_attribute("data-value")
    if isinstance(row["p_threat"], float) and math.isnan(row["p_threat"]):
        assert shown == "" and _field(pg, "p_threat").inner_text() == "n/a"
    else:
        assert float(shown) == pytest.approx(float(row["p_threat"]), rel=1e-12)
        # the text is the value to 4 significant digits
        assert float(_field(pg, "p_threat").inner_text()) == pytest.approx(
            float(row["p_threat"]), rel=1e-3, abs=0.0
        )


def test_the_viewer_in_chromium(page: Any, results_dir: Path, tmp_path: Path):
    # one test: under pytest-xdist every test of a module may land in its own worker, each
    # building the module's fixture (the pipeline run) again
    _check_the_page(page, results_dir)
    _check_target_clicks(page, results_dir, tmp_path)


def _check_the_page(page: Any, results_dir: Path) -> None:
    """Loaded offline, with the maps, the trajectory and every target on map and list."""
    assert page.get_attribute("body", "data-ready") == "true", page.inner_text("#run-info")
    targets = _targets(results_dir)
    assert len(targets) > 0, "the fixture session should give targets"
    origin = page.url.rstrip("/")
    assert page.requests and all(u.startswith(origin) for u in page.requests), page.requests
    assert not page.errors, page.errors
    assert page.locator("#map polyline.trajectory").count() == 1
    located = targets.dropna(subset=["easting", "northing"])
    assert page.locator("#map circle.target").count() == len(located)
    # every target lies inside the map's initial view (the maps' extent grown to hold them)
    outside = page.evaluate(
        "() => { const v = document.getElementById('map').viewBox.baseVal;"
        " return [...document.querySelectorAll('#map circle.target')].filter(c => {"
        " const x = c.cx.baseVal.value, y = c.cy.baseVal.value;"
        " return x < v.x || x > v.x + v.width || y < v.y || y > v.y + v.height; })"
        ".map(c => c.dataset.targetId); }"
    )
    assert outside == [], outside
    assert page.locator("#target-list tbody tr").count() == len(targets)
    ids = page.locator("#target-list tbody tr").evaluate_all(
        "rows => rows.map(r => r.dataset.targetId)"
    )
    assert ids == list(targets["target_id"])
    # the map layer image is loaded and the layers switch
    page.wait_for_function(
        "() => { const i = new Image(); i.src = document.getElementById('layer-image')"
        ".getAttribute('href'); return i.decode().then(() => i.naturalWidth > 0); }"
    )
    page.click('#layers button[data-layer="phase"]')
    page.wait_for_function("() => document.querySelector('#colourbar').textContent.includes('rad')")
    assert page.get_attribute("#layer-image", "href") == "/api/maps/phase.png"
    page.click('#layers button[data-layer="magnitude"]')


def _check_target_clicks(page: Any, results_dir: Path, tmp_path: Path) -> None:
    """A click on a target on the map shows its row of targets.csv and its fit; a click in
    the list, every other target's."""
    targets = _targets(results_dir)
    fitted = targets.dropna(subset=["easting", "northing", "polarizability_re"])
    assert len(fitted) > 0
    row = fitted.iloc[0]
    tid = str(row["target_id"])
    page.click(f'#map circle.target[data-target-id="{tid}"]')
    _check_details(page, row)
    assert page.locator(f'#map circle.target.selected[data-target-id="{tid}"]').count() == 1
    page.wait_for_function(
        "() => { const i = document.getElementById('fit-image');"
        " return !i.hidden && i.complete && i.naturalWidth > 0; }"
    )
    stats = page.inner_text("#fit-stats")
    assert "residual RMSE" in stats and "isotropic" in stats
    shot = tmp_path / "viewer.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    if os.environ.get(SCREENSHOT_ENV):
        shutil.copy(shot, os.environ[SCREENSHOT_ENV])
    for _, other in targets.iterrows():
        if other["target_id"] == tid:
            continue
        page.click(f'#target-list tbody tr[data-target-id="{other["target_id"]}"]')
        _check_details(page, other)
        page.wait_for_function(
            "() => !document.getElementById('fit-stats').textContent.startsWith('computing')"
        )
        if pd.isna(other["polarizability_re"]) or pd.isna(other["easting"]):
            assert "fit not available" in page.inner_text("#fit-stats")
        else:
            assert "residual RMSE" in page.inner_text("#fit-stats")
    assert not page.errors, page.errors
