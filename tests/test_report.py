"""``fcls report``: golden HTML, scenarios, escaping, bad input, and a real browser."""

import json
import os
import re
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from fcls_cli.cli import main
from fcls_cli.loop import simulate
from fcls_cli.report import make_report
from tests.conftest import make_config

GOLDEN = Path(__file__).parent / "golden" / "report.html"
STAMP = "2000-01-01T00:00:00+00:00"
XSS = "<script>alert(1)</script>"


def write(cfg, path, title="", label=None):
    simulate(cfg, title=title, label=label).to_hdf5(path, created_utc=STAMP)


@pytest.fixture
def logs(tmp_path, monkeypatch):
    """Three comparable short runs and one of another plant, in ./logs (relative paths)."""
    monkeypatch.chdir(tmp_path)
    d = Path("logs")
    d.mkdir()
    write(make_config("run.duration=10"), d / "a_none.h5", title=XSS)
    write(make_config("run.duration=10", "compensator.margin=4", "compensator.tanh_gain=1000",
                      compensator="coulomb"), d / "b_coulomb.h5", label="coulomb-lim1000")
    write(make_config("run.duration=10", compensator="lugre1"), d / "c_lugre1.h5")
    write(make_config("run.duration=10", "plant.Fc=2.2e-3", compensator="fixed"),
          d / "d_other.h5")
    return d


def scrub(html):
    html = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "data:image/png;base64,IMAGE", html)
    html = re.sub(r"\b[0-9a-f]{64}\b", "SHA256", html)
    return html.replace(STAMP, "TIMESTAMP")


def test_golden_html(logs):
    out = Path("report.html")
    make_report([logs], out, command="fcls report logs -o report.html", generated_utc=STAMP)
    html = scrub(out.read_text())
    assert "/tmp" not in html  # no absolute paths
    if os.environ.get("FCLS_UPDATE_GOLDEN"):
        GOLDEN.write_text(html)
    assert html == GOLDEN.read_text(), "run with FCLS_UPDATE_GOLDEN=1 to accept a change"


def test_scenarios_factors_and_escaping(logs):
    rep = make_report([logs], "r.html", json_path="m.json", csv_path="m.csv",
                      generated_utc=STAMP)
    assert len(rep.scenarios) == 2
    first, second = rep.scenarios
    assert [e.label for e in first.entries] == ["none", "coulomb-lim1000", "lugre1"]
    assert any("plant.Fc" in d for d in second.differs)
    assert second.notes and "baseline 'none'" in second.notes[0]
    assert all(e.factor is None for e in second.entries)  # never compared across scenarios
    fac = {e.label: e.factor for e in first.entries}
    # measured (the golden report): lugre1 43.5, coulomb-lim1000 2.99; bounds measured -+ 5 %
    # (was > 10 and > 2)
    assert fac["none"] == 1.0
    assert fac["lugre1"] == pytest.approx(43.5, rel=0.05)
    assert fac["coulomb-lim1000"] == pytest.approx(2.99, rel=0.05)
    html = Path("r.html").read_text()
    assert XSS not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    assert "<script" not in html.lower()  # the report runs no script at all
    data = json.loads(Path("m.json").read_text())
    assert data["scenarios"][0]["runs"][2]["factor"] == pytest.approx(fac["lugre1"])
    assert Path("m.csv").read_text().count("\n") == 5  # header + 4 runs


def test_same_inputs_same_file_but_the_timestamp(logs):
    make_report([logs], "one.html")
    make_report([logs], "two.html")
    strip = re.compile(r'<span class="generated">[^<]*</span>')
    assert strip.sub("", Path("one.html").read_text()) == strip.sub(
        "", Path("two.html").read_text())


def test_a_diverged_run_is_reported_not_a_number(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(make_config("run.duration=8"), Path("none.h5"))
    write(make_config("run.duration=8", "compensator.integration=naive", compensator="lugre1"),
          Path("naive.h5"))
    rep = make_report(["none.h5", "naive.h5"], "r.html")
    (sc,) = rep.scenarios
    naive = next(e for e in sc.entries if e.compensator == "lugre1")
    assert naive.diverged and naive.factor is None
    html = scrub(Path("r.html").read_text())
    assert "stopped at t =" in html and not re.search(r"(?i)\bnan\b", html)


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_cli_report_and_bad_input(logs, tmp_path):
    r = cli("report", logs, "-o", "ok.html", "--csv", "ok.csv")
    assert r.exit_code == 0, r.output
    assert "factor" in r.output
    empty = Path("empty")
    empty.mkdir()
    r = cli("report", empty, "-o", "x.html")
    assert r.exit_code == 1 and "holds no logs" in r.output and r.output.count("\n") == 1
    bad = Path("bad.h5")
    bad.write_text("not a log")
    r = cli("report", logs / "a_none.h5", bad, "-o", "x.html", "--json", "x.json")
    assert r.exit_code == 1 and "bad.h5: not an HDF5 file" in r.output
    assert not Path("x.html").exists() and not Path("x.json").exists()
    assert not list(Path(".").glob(".x.*"))  # no stray temporary file
    r = cli("report", logs, "-o", "b.html", "--baseline", "nothing")  # misspelt: no log has it
    assert r.exit_code == 2 and "--baseline 'nothing': no log has that label" in r.output
    assert r.output.count("\n") == 1 and not Path("b.html").exists()
    r = cli("report", logs / "c_lugre1.h5", "-o", "b.html")  # the default baseline absent
    assert r.exit_code == 0 and "factor" not in r.output  # factors omitted, with a note
    assert "reduction factors are omitted" in Path("b.html").read_text()
    r = cli("report", logs, "-o", "ok.html")
    assert r.exit_code == 2 and "--force" in r.output


def _chromium():
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path and shutil.which("chromedriver"):
            return path
    return None


@pytest.mark.skipif(_chromium() is None and not os.environ.get("FCLS_REQUIRE_BROWSER"),
                    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)")
def test_report_in_a_real_browser(logs):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    rep = make_report([logs], "browser.html")
    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run", "--disable-quic"):
        opts.add_argument(arg)
    opts.binary_location = _chromium()
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
    try:
        driver.set_window_size(900, 1000)
        driver.get(Path("browser.html").resolve().as_uri())
        driver.save_screenshot("browser.png")
        widths = driver.execute_script(
            "return Array.from(document.images).map(i => i.complete ? i.naturalWidth : 0)")
        page = driver.execute_script("return document.documentElement.clientWidth")
        rights = driver.execute_script(
            "return Array.from(document.images).map(i => i.getBoundingClientRect().right)")
        rows = driver.execute_script(
            "return Array.from(document.querySelectorAll('table.summary'))"
            ".map(t => t.tBodies[0].rows.length)")
        # every table fits the page or scrolls inside its own box
        tables = driver.execute_script(
            "return Array.from(document.querySelectorAll('table.summary, table.health'))"
            ".map(t => { const b = t.parentElement; return [t.getBoundingClientRect().right,"
            " b.getBoundingClientRect().right, getComputedStyle(b).overflowX]; })")
        scroll = driver.execute_script("return document.documentElement.scrollWidth")
        errors = [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    finally:
        driver.quit()
    assert not errors, errors
    assert Path("browser.png").stat().st_size > 0
    assert widths and all(w > 0 for w in widths)
    expected = sum(len(sc.figures) for sc in rep.scenarios)
    assert len(widths) == expected and expected >= 8  # every figure drawn is in the page
    assert all(r <= page + 0.5 for r in rights), (rights, page)
    for t_right, box_right, overflow in tables:
        assert box_right <= page + 0.5 and (t_right <= page + 0.5 or overflow == "auto")
    assert scroll <= page + 0.5  # nothing makes the page itself scroll sideways
    assert rows == [len(sc.entries) for sc in rep.scenarios] == [3, 1]
