"""The Snakemake report, opened and clicked through in headless Chromium (Debian's).

    python tests/check_report.py REPORT_HTML CONFIG [--out DIR]

CI runs it on its tiny study's report (tests/run_all.sh).  For every figure the registry puts
in the report for CONFIG (``umbrella.figures.registry``: category, subcategory, labels), it
clicks, as a reader would, through the report's menu -- Results, the category, the
subcategory, the figure's labels (a toggle, or the row of the table that has them), the eye --
and checks that the page shows that very file (the image's embedded ``filename=``, decoded:
``naturalWidth > 0``), then the info button, and that the caption shown is the entry's. The
Results menu must list exactly the registry's categories; the page may throw no JavaScript
exception and log no console error.  ``--out``: a screenshot per figure there.

Chromium is driven over ``--remote-debugging-pipe`` (the DevTools protocol as NUL-separated
JSON on file descriptors 3 and 4): nothing listens on a port, no driver or package is needed.
"""

from __future__ import annotations

import argparse
import base64
import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the flags a closed network needs (no background connections, no first-run work)
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1400,900")


class Chromium:
    """A headless Chromium of its own (a fresh profile directory, removed on :meth:`close`),
    spoken to over its debugging pipe; ``events`` collects what it sent besides replies."""

    def __init__(self, exe=None):
        exe = exe or shutil.which("chromium") or shutil.which("chromium-browser")
        if exe is None:
            sys.exit("check_report: no chromium on PATH (Debian package chromium)")
        self.profile = tempfile.mkdtemp(prefix="check-report-")

        def high(fd):  # above 9, so that the shell's 3<&N 4>&M cannot clobber one with the other
            new = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
            os.close(fd)
            return new

        r_cmd, w_cmd = map(high, os.pipe())  # commands: we write, Chromium reads its fd 3
        r_out, w_out = map(high, os.pipe())  # replies: Chromium writes its fd 4, we read
        sh = f'exec "$@" 3<&{r_cmd} 4>&{w_out} {r_cmd}<&- {w_out}>&-'
        self.proc = subprocess.Popen(
            ["bash", "-c", sh, "bash", exe, *FLAGS, f"--user-data-dir={self.profile}",
             "--remote-debugging-pipe", "about:blank"],
            pass_fds=(r_cmd, w_out), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            # (its crash database and caches too: under ~/.config and ~/.cache otherwise)
            env={**os.environ, "XDG_CONFIG_HOME": self.profile, "XDG_CACHE_HOME": self.profile})
        os.close(r_cmd)
        os.close(w_out)
        self._w, self._r = os.fdopen(w_cmd, "wb", buffering=0), os.fdopen(r_out, "rb", buffering=0)
        self._buf, self._id, self.events = b"", 0, []

    def _message(self):
        while b"\0" not in self._buf:
            chunk = self._r.read(1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed its debugging pipe")
            self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method, session=None, **params):
        """The result of one DevTools command (RuntimeError on its error)."""
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        self._w.write(json.dumps(msg).encode() + b"\0")
        while True:
            m = self._message()
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def close(self):
        try:
            self.send("Browser.close")
        except (RuntimeError, OSError):
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)


#: the rows of the menu's results table whose cells include every string of ``x``
ROWS = ("[...document.querySelectorAll('nav tbody tr')].filter(r => x.every(c =>"
        " [...r.querySelectorAll('td')].some(td => td.textContent.trim() === c)))")


class Page:
    """One tab, with what a reader does in it: evaluate, wait for, click, screenshot."""

    def __init__(self, browser, url):
        self.b = browser
        target = browser.send("Target.createTarget", url="about:blank")["targetId"]
        self.s = browser.send("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Runtime", "Page"):
            browser.send(f"{domain}.enable", session=self.s)
        browser.send("Page.navigate", session=self.s, url=url)

    def js(self, expression, arg=None):
        """``expression``'s value; with ``arg``, ``expression`` is a function's body applied to it
        (as ``x``)."""
        if arg is not None:
            expression = f"(x => {expression})({json.dumps(arg)})"
        r = self.b.send("Runtime.evaluate", session=self.s, expression=expression, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression[:80]}: {r['exceptionDetails'].get('text')}")
        return r["result"].get("value")

    def wait(self, expression, what, timeout=30.0):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            value = self.js(expression)
            if value:
                return value
            time.sleep(0.05)
        raise AssertionError(f"report: timed out waiting for {what}; the menu shows "
                             f"{' | '.join(self.nav_text().split())[:600]}")

    def click(self, selector=None, text=None, within=None):
        """A mouse click at the middle of the last element matching ``selector`` or with exactly
        ``text`` (a link, button, label or cell), optionally inside the element ``within``;
        False when there is none."""
        find = (f"[...(document.querySelector({json.dumps(within)}) || document).querySelectorAll("
                f"{json.dumps(selector or 'a, button, label, td, span')})]")
        if text is not None:
            find += f".filter(e => e.textContent.trim() === {json.dumps(text)})"
        xy = self.js(f"(() => {{ const es = {find}; if (!es.length) return null; const e = es[es.length - 1];"
                     f" e.scrollIntoView({{block: 'center'}}); const r = e.getBoundingClientRect();"
                     f" return [r.x + r.width / 2, r.y + r.height / 2]; }})()")
        if xy is None:
            return False
        for kind in ("mousePressed", "mouseReleased"):
            self.b.send("Input.dispatchMouseEvent", session=self.s, type=kind, x=xy[0], y=xy[1], button="left",
                        clickCount=1)
        return True

    def click_until(self, condition, what, tries=3, timeout=10.0, **where):
        """:meth:`click` (``where``) until ``condition`` holds: a click that lands while the page
        still lays out or re-renders is lost, so it is tried again (``tries`` times in all)."""
        for attempt in range(tries):
            if not self.click(**where):
                raise AssertionError(f"report: nothing to click for {what} ({where})")
            try:
                return self.wait(condition, what, timeout=timeout)
            except AssertionError:
                if attempt == tries - 1:
                    raise

    def tag(self, cells):
        """A selector of the one row of the menu's results table whose cells include ``cells``."""
        self.js("document.querySelectorAll('[data-check]').forEach(e => e.removeAttribute('data-check'))")
        self.js(ROWS + "[0].setAttribute('data-check', 'row')", cells)
        return "tr[data-check=row]"

    def nav_text(self):
        return self.js("(document.querySelector('nav') || document.body).innerText")

    def screenshot(self, path):
        data = self.b.send("Page.captureScreenshot", session=self.s, format="png")["data"]
        Path(path).write_bytes(base64.b64decode(data))


def expected(configfile):
    """``[(name, category, subcategory, labels, file name, caption file)]`` of the report's
    figures for the config (the registry's, as the Snakefile validates the config)."""
    from umbrella.figures import registry as FIG
    from umbrella.study.config import load, load_yaml

    cfg = load(given=load_yaml(configfile))
    out = []
    for fig in FIG.figures(cfg, target="all"):
        if fig.entry.caption is None:
            continue
        for key, path in fig.files.items():
            out.append((fig.name, fig.entry.category, fig.subcategory, fig.labels(key) or {}, Path(path).name,
                        ROOT / "workflow" / fig.entry.caption))
    return out


def caption_words(rst):
    """The first words of a caption file's text as a reader sees them: rst markup dropped, up to
    its first template field (``{{ ... }}``, which the report fills in)."""
    text = re.sub(r"[`*_|\\]|:math:", " ", Path(rst).read_text().split("{{")[0])
    return " ".join(text.split()[:6])


def check(report, configfile, out=None):
    figures = [f for f in expected(configfile) if f[4].endswith(".png")]
    assert figures, f"no PNG figure of {configfile} is in the report"
    b = Chromium()
    try:
        page = Page(b, Path(report).resolve().as_uri())
        page.wait("(document.querySelector('nav') || {innerText: ''}).innerText.toLowerCase().includes('results')",
                  "the report's menu")
        menu = [ln.strip() for ln in page.nav_text().split("\n") if ln.strip()]
        shown = menu[[ln.lower() for ln in menu].index("results") + 1:]
        cats = sorted({f[1] for f in figures})
        assert sorted(shown) == cats, f"Results menu {shown}, the registry's categories {cats}"
        for name, cat, sub, labels, fname, rst in figures:
            page.click(text="Results", within="nav")  # back to the categories (the home page has no such link)
            table = "!!document.querySelector('nav a[iconname=eye]')"
            has_sub = f"document.querySelector('nav').innerText.includes({json.dumps(sub)})" if sub else table
            page.click_until(has_sub, f"{cat} > {sub}", text=cat, within="nav")
            if sub:
                page.click_until(table, f"{name}'s results table", text=sub, within="nav")
            # a label with a toggle is set there; the others name the table's row
            row = []
            for key, value in labels.items():
                toggle = f"document.getElementById('toggle-{key}-{value}')"
                if page.js(f"!!{toggle}"):
                    page.click_until(f"{toggle}.checked", f"{name}: {key} {value} set",
                                     selector=f"label[for='toggle-{key}-{value}']", within="nav")
                else:
                    row.append(value)
            n_rows = page.js(ROWS + ".length", row)
            assert n_rows == 1, f"{name}: {n_rows} rows with labels {row} under {cat!r} > {sub!r}"
            src = json.dumps(f"filename={fname}")
            page.click_until(f"[...document.images].some(i => i.src.includes({src}) && i.complete && i.naturalWidth > 0)",
                             f"{name}: {fname} shown", selector="a[iconname=eye]", within=page.tag(row))
            if out:
                page.screenshot(Path(out) / f"{name}.png")
            words = caption_words(rst)
            page.click_until(f"document.body.innerText.replace(/\\s+/g, ' ').includes({json.dumps(words)})",
                             f"{name}: its caption ({words!r}...)", selector="a[iconname=information-circle]",
                             within=page.tag(row))
        thrown = [e["params"]["exceptionDetails"].get("text") for e in b.events if e["method"] == "Runtime.exceptionThrown"]
        errors = [" ".join(str(a.get("value", a.get("description", ""))) for a in e["params"]["args"])
                  for e in b.events if e["method"] == "Runtime.consoleAPICalled" and e["params"]["type"] == "error"]
        assert not thrown and not errors, f"JavaScript exceptions {thrown}, console errors {errors}"
    finally:
        b.close()
    return len(figures), cats


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report")
    ap.add_argument("config")
    ap.add_argument("--out", help="a screenshot per figure in this directory")
    a = ap.parse_args(argv)
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    n, cats = check(a.report, a.config, a.out)
    print(f"report ok: {n} figures in {len(cats)} categories shown and captioned in headless Chromium "
          f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
