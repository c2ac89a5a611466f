"""The review page: its API over a real run folder, and the page itself in headless Chromium
(answered by key and by click, reloaded, and labels.json checked after every step)."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest

from factories import make_robomimic

pytest.importorskip("torch")
pytest.importorskip("flask")

FAST = ["--num-positive", "30", "--num-negative", "30", "--epochs", "1", "-q", "--no-report"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    from typer.testing import CliRunner

    from s2i.cli.main import app

    tmp = tmp_path_factory.mktemp("review")
    mixed = make_robomimic(tmp / "mixed.hdf5", n=5, length=60, seed=1)
    expert = make_robomimic(tmp / "expert.hdf5", n=2, length=60, seed=2)
    r = CliRunner().invoke(app, ["run", str(mixed), "--expert", str(expert), "-o", str(tmp / "a.hdf5"),
                                 "--queries", "3", *FAST])
    assert r.exit_code == 0, r.output
    return tmp / "a_s2i"


@pytest.fixture
def fresh(run_dir, tmp_path) -> Path:
    """A copy of the run folder (each test answers from the start), beside the run's datasets."""
    copy = run_dir.parent / f"copy_{tmp_path.name}_s2i"
    shutil.copytree(run_dir, copy)
    yield copy
    shutil.rmtree(copy)


def _labels(run: Path) -> list[dict]:
    path = run / "labels.json"
    return json.loads(path.read_text())["labels"] if path.exists() else []


def test_the_api_answers_skips_undoes_and_saves_each_answer(fresh):
    from s2i.review.app import create_app
    from s2i.review.review import Review

    client = create_app(Review(fresh)).test_client()
    s = client.get("/api/state").get_json()
    first = s["current"]
    assert s["left"] == 3 and s["answered"] == 0 and first["id"] == 0
    s = client.post("/api/answer", json={"id": first["id"], "quality": "high"}).get_json()
    assert _labels(fresh) == [{"demo": first["demo"], "start": first["start"], "end": first["end"], "quality": "high"}]
    assert s["left"] == 2 and s["current"]["id"] == 1
    s = client.post("/api/skip", json={"id": 1}).get_json()
    assert s["current"]["id"] == 2 and len(_labels(fresh)) == 1
    s = client.post("/api/undo", json={}).get_json()  # the skip
    assert s["current"]["id"] == 1
    s = client.post("/api/undo", json={}).get_json()  # the answer
    assert s["current"]["id"] == 0 and _labels(fresh) == []
    r = client.post("/api/answer", json={"id": 0, "quality": "maybe"})
    assert r.status_code == 400 and "high or low" in r.get_json()["error"]
    for part in ("path", "profile"):
        r = client.get(f"/segment/0/{part}.png")
        assert r.status_code == 200 and r.data[:8] == b"\x89PNG\r\n\x1a\n"
    assert client.get("/segment/0/frame/start.png").status_code == 404  # a state-based dataset
    # a new review of the folder starts where the last one stopped
    client.post("/api/answer", json={"id": 0, "quality": "low"})
    again = create_app(Review(fresh)).test_client().get("/api/state").get_json()
    assert again["current"]["id"] == 1 and again["answered"] == 1


def _browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (chromium and driver):
        pytest.skip("needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1200,900"):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(driver), options=opts)


def _wait(check, seconds=30.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError("the page did not get there in time")


def test_the_page_in_a_headless_browser(fresh, monkeypatch):
    monkeypatch.setenv("SE_OFFLINE", "true")  # Selenium must not try to download a driver
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys  # noqa: F401

    from s2i.review.app import make_server

    server = make_server(fresh)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    browser = _browser()
    try:
        url = f"http://127.0.0.1:{server.server_port}/"
        assert server.server_address[0] == "127.0.0.1"
        browser.get(url)
        query = lambda: browser.find_element(By.TAG_NAME, "body").get_attribute("data-query")  # noqa: E731
        _wait(lambda: query() == "0")
        assert "steps" in browser.find_element(By.ID, "where").text
        _wait(lambda: all(img.get_attribute("naturalWidth") not in (None, "0")
                          for img in browser.find_elements(By.CSS_SELECTOR, "#figs img")))
        body = browser.find_element(By.TAG_NAME, "body")
        body.send_keys("h")  # by key
        _wait(lambda: query() == "1")
        assert [x["quality"] for x in _labels(fresh)] == ["high"]
        browser.find_element(By.ID, "low").click()  # by click
        _wait(lambda: query() == "2")
        assert [x["quality"] for x in _labels(fresh)] == ["high", "low"]
        body.send_keys("s")
        _wait(lambda: browser.find_element(By.ID, "done").is_displayed())
        body.send_keys("u")  # undo the skip
        _wait(lambda: query() == "2")
        body.send_keys("u")  # undo the low
        _wait(lambda: query() == "1")
        assert [x["quality"] for x in _labels(fresh)] == ["high"]
        browser.refresh()  # nothing is lost, the answered one is not asked again
        _wait(lambda: query() == "1")
        body = browser.find_element(By.TAG_NAME, "body")
        body.send_keys("l")
        _wait(lambda: query() == "2")
        browser.find_element(By.ID, "high").click()
        done = _wait(lambda: browser.find_element(By.ID, "done").is_displayed() and browser.find_element(By.ID, "refit"))
        assert "s2i run --config" in done.text and "--labels" in done.text
        assert [x["quality"] for x in _labels(fresh)] == ["high", "low", "high"]
    finally:
        browser.quit()
        server.shutdown()
        thread.join(5)


@pytest.mark.parametrize("command", [["query", "-n", "2"], ["review", "--no-browser"]])
def test_a_folder_that_is_not_a_run_is_refused_in_one_line(tmp_path, command):
    from typer.testing import CliRunner

    from s2i.cli.main import app

    (tmp_path / "empty").mkdir()
    for folder, what in ((tmp_path / "nowhere", "does not exist"),
                         (tmp_path / "empty", "is not a finished run folder (no summary.json)")):
        r = CliRunner().invoke(app, [command[0], str(folder), *command[1:]])
        assert r.exit_code == 2 and r.output.count("\n") == 1, r.output
        assert f"error: {folder} {what}; give the <OUT stem>_s2i/ folder that `s2i run` wrote" in r.output
    assert not (tmp_path / "empty" / "queries.json").exists() and not (tmp_path / "nowhere").exists()


def test_the_refit_command_writes_the_next_round_to_a_new_output(fresh):
    import tomllib

    from s2i.review.review import Review

    out = Path(tomllib.loads((fresh / "config.toml").read_text())["run"]["out"])
    cmd = Review(fresh).refit_command()
    assert f"--config {fresh / 'config.toml'} --labels {fresh / 'labels.json'} -o {out.parent / 'a_round2.hdf5'} " in cmd
    (out.parent / "a_round2.hdf5").write_bytes(b"")  # taken: the next free round
    try:
        assert f"-o {out.parent / 'a_round3.hdf5'} " in Review(fresh).refit_command()
    finally:
        (out.parent / "a_round2.hdf5").unlink()
    config = (fresh / "config.toml").read_text().replace(str(out), str(out.parent / "a_round7.hdf5"))
    (fresh / "config.toml").write_text(config)
    assert f"-o {out.parent / 'a_round8.hdf5'} " in Review(fresh).refit_command()
