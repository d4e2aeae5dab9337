"""The static leaderboard site, opened in a real headless browser (Chromium from Debian's packages,
driven by Selenium through chromedriver): the tables hold the results files' numbers, the agent
links lead to agent pages with the results headers, and a screenshot is taken."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from factorynav import shipped
from factorynav.leaderboard import tables
from factorynav.leaderboard.site import build_site, slug

from test_leaderboard import results_dir, write_results  # noqa: F401  (the fixture and its writer)


@pytest.fixture
def site(results_dir, tmp_path):  # noqa: F811
    write_results(results_dir / "alpha" / "FactoryNav-Region1-v0-train.jsonl", "alpha", "FactoryNav-Region1-v0",
                  "train", 55)
    built = tables.build(sorted(results_dir.rglob("*.jsonl")), tmp_path / "board")
    index = build_site(built, tmp_path / "board" / "site",
                       figures={"Success, held-out targets": tmp_path / "board" / "figures" / "success_heldout.png"})
    return built, index


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    assert chromium and driver, "Chromium and chromedriver are part of the set-up (setup.sh installs them)"
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,2000"):
        opts.add_argument(flag)
    b = webdriver.Chrome(service=Service(driver), options=opts)
    yield b
    b.quit()


def test_front_page_tables_hold_the_results_numbers(site, browser, tmp_path):
    from selenium.webdriver.common.by import By

    built, index = site
    browser.get(index.as_uri())
    assert "FactoryNav leaderboard" in browser.title
    for split in tables.SPLITS:
        for metric in tables.TABLE_METRICS:
            _head, rows = tables.table(built["runs"], metric, split)
            shown = browser.find_element(By.CSS_SELECTOR, f'table[data-metric="{metric}"][data-split="{split}"]')
            got = [[td.text for td in tr.find_elements(By.TAG_NAME, "td")]
                   for tr in shown.find_elements(By.CSS_SELECTOR, "tbody tr")]
            assert got == rows, (metric, split)
    heldout = browser.find_element(By.CSS_SELECTOR, 'table[data-metric="success_rate"][data-split="heldout"]')
    cell = heldout.find_element(By.CSS_SELECTOR, 'td[data-task="FactoryNav-Region1-v0"]')
    assert cell.text == "90.0 %"  # alpha's 90 of 100 in the results file
    assert "paper (Table I)" in heldout.text and "95.0 %" in heldout.text
    failures = browser.find_element(By.CSS_SELECTOR, "table.failures")
    got = [[td.text for td in tr.find_elements(By.TAG_NAME, "td")] for tr in failures.find_elements(By.CSS_SELECTOR, "tbody tr")]
    assert got == tables.failure_table(built["runs"], "heldout")[1] and len(got) == 10  # two agents, five tasks
    img = browser.find_element(By.CSS_SELECTOR, "img")
    assert browser.execute_script("return arguments[0].naturalWidth", img) > 100  # the bar chart loads from disk
    assert browser.save_screenshot(str(tmp_path / "front.png"))
    assert (tmp_path / "front.png").stat().st_size > 10_000


def test_agent_link_opens_its_page_with_the_headers(site, browser, tmp_path):
    from selenium.webdriver.common.by import By

    built, index = site
    browser.get(index.as_uri())
    browser.find_element(By.LINK_TEXT, "alpha").click()
    assert browser.current_url.endswith(f"agents/{slug('alpha')}.html")
    body = browser.find_element(By.TAG_NAME, "body").text
    assert "alpha" in browser.title and "0123456789ab" in body  # the code revision of its results header
    from factorynav.benchmark.results import platform_info

    assert platform_info()["cpu"] in body  # and the machine it was made on
    rows = browser.find_elements(By.CSS_SELECTOR, "table.runs tbody tr")
    assert len(rows) == 6  # five held-out cells and one training cell
    assert any("FactoryNav-Region1-v0" in r.text and "train" in r.text and "55.0 %" in r.text for r in rows)
    geodesic = browser.find_element(By.CSS_SELECTOR, "img")
    assert browser.execute_script("return arguments[0].naturalWidth", geodesic) > 100
    browser.find_element(By.LINK_TEXT, "FactoryNav leaderboard").click()
    assert browser.current_url.endswith("index.html")
    assert browser.save_screenshot(str(tmp_path / "agent.png"))


def test_leaderboard_command_writes_the_site(results_dir, tmp_path):  # noqa: F811
    shipped_videos = sorted((shipped.LEADERBOARD / "videos").glob("*.mp4"))
    assert shipped_videos, "the shipped site embeds a few episode videos"
    cmd = [sys.executable, "-m", "factorynav.benchmark.cli", "leaderboard", "--results-dir", str(results_dir),
           "--out", str(tmp_path / "lb"), "--wandb-mode", "disabled", "--videos"]
    out = subprocess.run(cmd + [str(shipped_videos[0])], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    index = tmp_path / "lb" / "site" / "index.html"
    assert index.is_file() and (tmp_path / "lb" / "site" / "agents" / "beta.html").is_file()
    assert f'src="videos/{shipped_videos[0].name}"' in index.read_text()
    assert (tmp_path / "lb" / "site" / "videos" / shipped_videos[0].name).stat().st_size > 10_000
    bad = subprocess.run(cmd + [str(results_dir)], capture_output=True, text=True)
    assert bad.returncode == 2 and "is not an .mp4 file" in bad.stderr
    assert "<script" not in index.read_text() and "http" not in index.read_text().split("<body>")[1]  # nothing remote
