"""ssins report: one page per kind, each from a small real run of its command; checked with an HTML parser and,
when Debian's ``chromium`` is installed (.ci/run installs it), in headless Chromium at 1,400 px: screenshots,
nothing wider than the window, every table header with a unit or unitless by design, every image decoded.

Set SSINS_REPORT_SCREENSHOTS=DIR to keep the screenshots (one PNG per page kind).
"""

import base64
import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest
from headless_chromium import EXECUTABLE, Chromium

from space_stable_ins import cli
from space_stable_ins.report import html as report
from space_stable_ins.resources import config_path

SSINS = str(Path(sys.executable).parent / "ssins")
#: one worker builds the pages once (the module fixture would run on every worker that takes one of these tests)
pytestmark = pytest.mark.xdist_group("report_pages")
KINDS = ("budget", "physics", "montecarlo", "covariance", "attribution", "compare", "run", "bandwidth")
WIDTH = 1400
UNIT = re.compile(r"\[[^\]]+\]$")


class PageParser(HTMLParser):
    """Tags, image sources, header cells (text, class), figure captions, references."""

    def __init__(self):
        super().__init__()
        self.tags, self.images, self.headers, self.captions, self.refs, self.cells = [], [], [], [], [], []
        self._open = None

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src", ""))
        for key in ("src", "href"):
            if key in a and tag != "img":
                self.refs.append(a[key])
        if tag in ("th", "td", "figcaption"):
            self._open = [tag, a.get("class", ""), ""]

    def handle_data(self, data):
        if self._open:
            self._open[2] += data

    def handle_endtag(self, tag):
        if self._open and tag == self._open[0]:
            kind, cls, text = self._open
            {"th": self.headers, "td": self.cells, "figcaption": self.captions}[kind].append(
                (text.strip(), cls) if kind == "th" else text.strip())
            self._open = None


def parse(path):
    text = Path(path).read_text()
    p = PageParser()
    p.feed(text)
    return text, p


def _run(argv):
    assert cli.main(argv) == 0, argv


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """{kind: HTML page} written by ``ssins report`` from each command's output (short runs)."""
    d = tmp_path_factory.mktemp("reports")
    full, paper = str(config_path("full_random.yaml")), str(config_path("paper_168h.yaml"))
    _run(["budget", "--no-check", "--physics", "--days", "1", "--json", str(d / "budget.json"), "--out", str(d)])
    _run(["montecarlo", "--scenario", full, "--runs", "4", "--hours", "0.5", "--covariance", "--json",
          str(d / "mc.json"), "--out", str(d)])
    _run(["covariance", "--scenario", full, "--hours", "2", "--json", str(d / "cov.json"), "--out", str(d)])
    _run(["attribute", paper, "--hours", "0.5", "--json", str(d / "attr.json"), "--out", str(d)])
    _run(["run", paper, "--hours", "1", "--out", str(d / "run")])
    for name, seed in (("a", "1"), ("b", "2")):
        _run(["run", paper, "--hours", "0.2", "--seed", seed, "--out", str(d / f"run_{name}"),
              "--record", str(d / f"{name}.mcap")])
    _run(["compare", str(d / "a.mcap"), str(d / "b.mcap"), "--json", str(d / "cmp.json"), "--out", str(d)])
    _run(["study", "bandwidth", "--bandwidths", "10,100", "--modes", "rate", "--window-s", "120", "--hours", "1",
          "--json", str(d / "bw" / "bw.json")])
    sources = {"budget": d / "budget.json", "physics": d / "budget_physics.json", "montecarlo": d / "mc.json",
               "covariance": d / "cov.json", "attribution": d / "attr.json", "compare": d / "cmp.json",
               "run": d / "run", "bandwidth": d / "bw" / "bw.json"}
    out = {}
    for kind, src in sources.items():        # in this process: the console script is run by the bad-input test
        _run(["report", str(src)])
        out[kind] = src / "report.html" if src.is_dir() else src.with_suffix(".html")
    return out


@pytest.mark.parametrize("kind", KINDS)
def test_page_states_inputs_units_captions_and_is_self_contained(pages, kind):
    text, p = parse(pages[kind])
    assert "<h2>Inputs</h2>" in text and "<h2>Verdict</h2>" in text, kind
    assert p.headers, kind
    for label, cls in p.headers:
        assert UNIT.search(label) or "unitless" in cls.split(), (kind, label, cls)
        assert not re.search(r"\blon\b|_", label), (kind, label)          # east, not lon; no raw JSON keys
    assert p.images and len(p.captions) == len(p.images)
    for cap in p.captions:
        assert len(cap) > 40 and not cap.endswith(".png"), (kind, cap)       # says what the figure shows
    for src in p.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]).startswith(report.PNG_SIGNATURE)
    assert not p.refs and "http://" not in text and "https://" not in text and "<script" not in text


def test_pages_say_what_an_engineer_needs(pages):
    mc_text = Path(pages["montecarlo"]).read_text()
    assert "4 × 0.5 h" in mc_text and "SeedSequence" in mc_text                 # runs and seeds
    assert "gyro: bias 0.0001, 0.0001, 0.0001 °/h" in mc_text              # the error model, with units
    assert "cry wolf at most 1 %" in mc_text or "DISAGREE" in mc_text       # the verdict in words
    attr = Path(pages["attribution"]).read_text()
    assert "share of the mean-square radial error [%]" in attr and re.search(r"<td>\d+\.\d\d</td>", attr)
    budget = Path(pages["budget"]).read_text()
    assert "Requirement allocation: 1 nmile in 1 day at 40° N" in budget and "α_xz [″]" in budget
    bw = Path(pages["bandwidth"]).read_text()
    for needle in ("gain margin down [dB]", "delay margin [ms]", "computation delay", "10 Hz can stabilise",
                   "unstable with the 10-Hz sensor"):
        assert needle in bw, needle


@pytest.mark.parametrize("content,message", [
    ("{not json", "not valid JSON"), ('{"rows": []}', "no top-level 'kind'"),
    ('{"kind": "x", "rows": {"a": 1}}', "list of flat mappings"),
    ('{"kind": "x", "rows": [{"a": [1, [2]]}]}', "column 'a'"),
    ('{"kind": "x", "plots": ["missing.png"]}', "plot 'missing.png' not found"),
    ('{"kind": "bandwidth", "rows": [{"mode": "rate"}]}', "not a readable bandwidth study")])
def test_bad_inputs_give_one_clear_line(tmp_path, content, message):
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    proc = subprocess.run([SSINS, "report", str(bad)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


CHECK_JS = """(() => {
  const W = window.innerWidth, wide = [];
  for (const el of document.body.querySelectorAll('*')) {
    const r = el.getBoundingClientRect();
    if ((r.width > 0 || r.height > 0) && (r.right > W + 0.5 || r.left < -0.5))
      wide.push(el.tagName + ' ' + Math.round(r.left) + '..' + Math.round(r.right) + ' ' +
                (el.textContent || '').slice(0, 40));
    if (el.scrollWidth > el.clientWidth + 1 && getComputedStyle(el).overflowX === 'hidden')
      wide.push('clipped ' + el.tagName);
  }
  const noUnit = [...document.querySelectorAll('th')]
    .filter(th => !th.classList.contains('unitless') && !/\\[[^\\]]+\\]$/.test(th.textContent.trim()))
    .map(th => th.textContent);
  const im = [...document.images];
  return {width: W, scrollWidth: document.documentElement.scrollWidth, wide, noUnit, headers:
          document.querySelectorAll('th').length, images: im.length,
          decoded: im.filter(i => i.complete && i.naturalWidth > 0).length};
})()"""


@pytest.mark.skipif(EXECUTABLE is None, reason="chromium is not installed (Debian: apt-get install -y chromium)")
def test_pages_in_headless_chromium_fit_1400_px(pages, tmp_path):
    keep = os.environ.get("SSINS_REPORT_SCREENSHOTS")
    results = {}
    with Chromium(str(tmp_path / "profile")) as browser:
        for kind in KINDS:
            browser.open(pages[kind].resolve().as_uri(), width=WIDTH)
            results[kind] = browser.evaluate(CHECK_JS)
            shot = browser.screenshot(tmp_path / f"report_{kind}.png", width=WIDTH)
            assert Path(shot).read_bytes().startswith(report.PNG_SIGNATURE)
            if keep:
                Path(keep).mkdir(parents=True, exist_ok=True)
                shutil.copy(shot, Path(keep) / Path(shot).name)
    for kind, r in results.items():
        assert r["width"] == WIDTH and r["scrollWidth"] <= WIDTH, (kind, r)
        assert not r["wide"], (kind, r["wide"][:5])
        assert r["headers"] > 0 and not r["noUnit"], (kind, r["noUnit"])
        assert r["images"] > 0 and r["decoded"] == r["images"], (kind, r)
    print({k: json.dumps({"images": r["images"], "headers": r["headers"]}) for k, r in results.items()})
