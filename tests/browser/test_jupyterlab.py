"""The course as a student meets it: `vatutor start`, JupyterLab in headless Chromium.

Lecture 03 (body model, live 3D views, sliders, an exercise) and one training
lecture run in a real kernel with the live (trame) backend. Screenshots go to
the test's temp folder (``shots/``). The server and Chromium are started by
the fixtures and stopped by pid whatever happens.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
import torch

from browsing import changed, not_blank
from servers import vatutor_server
from vatutor.exercises import check

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "vatutor-browser-test"
LECTURE = "03_body_models_and_lbs.ipynb"
TRAINING = "04_articulated_occupancy.ipynb"

pytestmark = pytest.mark.browser


def server_env(home: Path) -> dict:
    """A hermetic Jupyter: its own config (the app object exposed to the test, no news pop-up)."""
    config, settings = home / "config", home / "settings"
    config.mkdir(parents=True)
    (config / "jupyter_server_config.json").write_text(json.dumps(
        {"LabApp": {"expose_app_in_browser": True}, "ServerApp": {"open_browser": False}}))
    notification = settings / "@jupyterlab" / "apputils-extension"
    notification.mkdir(parents=True)
    (notification / "notification.jupyterlab-settings").write_text(json.dumps({"fetchNews": "false"}))
    env = {k: v for k, v in os.environ.items() if k not in ("PYVISTA_JUPYTER_BACKEND",)}
    env.update(JUPYTER_CONFIG_DIR=str(config), JUPYTERLAB_SETTINGS_DIR=str(settings),
               JUPYTER_RUNTIME_DIR=str(home / "runtime"), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONPATH=str(ROOT))
    return env


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    home = tmp_path_factory.mktemp("lab")
    with vatutor_server(home / "course", cwd=home, env=server_env(home), token=TOKEN,
                        log=home / "server.log") as base:
        yield base, home


@pytest.fixture(scope="module")
def shots(lab):
    folder = lab[1] / "shots"
    folder.mkdir(exist_ok=True)
    return folder


# ---------------------------------------------------------------- JupyterLab through its app object

OPEN = """async (path) => {
  const app = window.jupyterapp;
  const w = await app.commands.execute('docmanager:open', {path});
  await w.context.ready; await w.sessionContext.ready;
  return w.sessionContext.session ? w.sessionContext.session.kernel.name : null;
}"""

STATE = r"""() => {
  const w = window.jupyterapp.shell.currentWidget;
  const cells = w.content.widgets.filter(c => c.model.type === 'code');
  const errors = [], reprs = [];
  for (const c of cells) for (const o of c.model.outputs.toJSON()) {
    if (o.output_type === 'error') errors.push(c.model.id + ': ' + o.ename + ': ' + o.evalue);
    const text = o.data && o.data['text/plain'] ? [].concat(o.data['text/plain']).join('') : '';
    if (o.output_type === 'execute_result' && !(o.data && o.data['application/vnd.jupyter.widget-view+json'])
        && /<[^>]* at 0x[0-9a-f]+>|^\[?<matplotlib|^Text\(|^<Axes/.test(text))
      reprs.push(c.model.id + ': ' + text.slice(0, 120));
  }
  return {status: w.sessionContext.session.kernel.status, errors, reprs,
          done: cells.filter(c => c.model.executionCount !== null).length, total: cells.length,
          busy: cells.filter(c => c.promptNode && c.promptNode.textContent.includes('*')).length};
}"""

RUN_CELLS = """async (ids) => {
  const app = window.jupyterapp, nb = app.shell.currentWidget.content;
  for (const id of ids) {
    nb.activeCellIndex = nb.widgets.findIndex(c => c.model.id === id);
    await app.commands.execute('notebook:run-cell');
  }
}"""

SET_SOURCE = """([id, text]) => {
  const c = window.jupyterapp.shell.currentWidget.content.widgets.find(c => c.model.id === id);
  c.model.sharedModel.setSource(text);
}"""

OUTPUT_TEXT = """(id) => {
  const c = window.jupyterapp.shell.currentWidget.content.widgets.find(c => c.model.id === id);
  return c.outputArea.node.innerText;
}"""


def open_notebook(page, base: str, path: str) -> None:
    page.goto(f"{base}/lab?token={TOKEN}")
    page.wait_for_function("() => window.jupyterapp && window.jupyterapp.started !== undefined", timeout=120_000)
    page.evaluate("() => window.jupyterapp.started")
    page.wait_for_selector(".jp-DirListing-item", timeout=120_000)
    assert page.evaluate(OPEN, path) == "python3"


def wait_idle(page, timeout: float, expect_all: bool = True) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        for button in page.locator(".jp-Dialog .jp-mod-accept").all():   # e.g. "Select Kernel"
            button.click()
        state = page.evaluate(STATE)
        if state["errors"]:
            return state
        if state["status"] == "idle" and not state["busy"] and (not expect_all or state["done"] == state["total"]):
            return state
        if time.monotonic() > deadline:
            raise TimeoutError(f"cells still running after {timeout} s: {state}")
        time.sleep(1.0)


def run_all(page, timeout: float = 240) -> dict:
    page.evaluate("() => window.jupyterapp.commands.execute('notebook:run-all-cells')")
    time.sleep(1.0)
    return wait_idle(page, timeout)


def views(page):
    """The 3D views: trame iframes in the outputs."""
    return page.locator(".jp-OutputArea-output iframe")


def view_png(page, frame_el, timeout: float = 60) -> bytes:
    """A screenshot of one trame view once it shows a picture."""
    frame_el.scroll_into_view_if_needed()
    frame = frame_el.content_frame
    frame.locator("canvas, img").first.wait_for(state="attached", timeout=timeout * 1000)
    deadline, png = time.monotonic() + timeout, b""
    while time.monotonic() < deadline:
        png = frame_el.screenshot()
        if not_blank(png) > 0.03:
            break
        time.sleep(1.0)
    return png


def drag(page, el, dx: int = 160, dy: int = 40) -> None:
    box = el.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x + dx * k / 10, y + dy * k / 10)
        time.sleep(0.03)
    page.mouse.up()


def cell_id(path: Path, first_line: str) -> tuple:
    """(id of the code cell starting with first_line, id of the next code cell)."""
    cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
    for i, c in enumerate(cells):
        if "".join(c["source"]).startswith(first_line):
            return c["id"], cells[i + 1]["id"]
    raise LookupError(first_line)


WRONG_RODRIGUES = '''# Exercise 03.rodrigues (2 points)
def rodrigues(rotvec):
    """A wrong answer: always the identity."""
    return torch.eye(3).expand(*rotvec.shape[:-1], 3, 3).clone()
'''


def wrong_rodrigues():
    """WRONG_RODRIGUES as a function of this process, for check()."""
    namespace = {"torch": torch}
    exec(WRONG_RODRIGUES, namespace)
    return namespace["rodrigues"]


def test_lecture_03_live(browser, lab, shots):
    base, home = lab
    page = browser.contexts[0].new_page()
    page.set_viewport_size({"width": 1400, "height": 1000})
    try:
        t0 = time.monotonic()
        open_notebook(page, base, LECTURE)
        state = run_all(page)
        page.screenshot(path=str(shots / "03_after_run_all.png"))
        assert not state["errors"], state["errors"]
        assert state["done"] == state["total"], state
        assert not state["reprs"], f"stray reprs above figures: {state['reprs']}"
        ran = time.monotonic() - t0

        # maths rendered by MathJax, no raw $...$ left in the first cell
        assert page.locator(".jp-MarkdownOutput mjx-container").count() > 5

        # the 3D figures are live trame views that show a body
        frames = views(page)
        assert frames.count() >= 4, f"expected live 3D views, found {frames.count()} iframes"
        first = frames.nth(0)
        before = view_png(page, first)
        (shots / "03_view_first.png").write_bytes(before)
        assert not_blank(before) > 0.03, "the first 3D view is blank"

        for k in range(1, min(frames.count(), 4)):         # the side-by-side figures show too
            png = view_png(page, frames.nth(k))
            (shots / f"03_view_{k + 1}.png").write_bytes(png)
            assert not_blank(png) > 0.03, f"3D view {k + 1} is blank"
        first.scroll_into_view_if_needed()

        # rotating the view changes the picture
        assert "/proxy/" in first.get_attribute("src")       # through the Jupyter server's own port
        drag(page, first, dx=260, dy=30)
        deadline, after = time.monotonic() + 30, before
        while time.monotonic() < deadline and changed(before, after) < 0.02:
            time.sleep(1.0)                                  # the still frame after the drag
            after = first.screenshot()
        (shots / "03_view_first_dragged.png").write_bytes(after)
        assert changed(before, after) > 0.02, "dragging the 3D view did not rotate it"

        # the left elbow slider re-renders the body
        slider = page.locator(".widget-hslider", has=page.locator(".widget-label", has_text="left_elbow y"))
        assert slider.count() == 1, "no 'left_elbow y' slider"
        slider.scroll_into_view_if_needed()
        panel = slider.locator("xpath=ancestor::div[contains(@class,'jp-OutputArea-output')][1]")
        assert panel.locator("iframe").count() == 1, "the sliders should drive a live 3D view"
        live_view = panel.locator("iframe")
        pose_before = view_png(page, live_view)
        panel.screenshot(path=str(shots / "03_sliders_panel_before.png"))
        (shots / "03_sliders_before.png").write_bytes(pose_before)
        readout = slider.locator(".widget-readout")
        readout.click()
        page.keyboard.press("Control+A")
        page.keyboard.type("-90")
        page.keyboard.press("Enter")
        deadline, pose_after = time.monotonic() + 30, pose_before
        while time.monotonic() < deadline and changed(pose_before, pose_after) < 0.005:
            time.sleep(1.0)
            pose_after = live_view.screenshot()
        (shots / "03_sliders_after.png").write_bytes(pose_after)
        panel.screenshot(path=str(shots / "03_sliders_panel_after.png"))
        # the forearm moves (about 1% of the view); a re-framed camera would move everything
        assert 0.005 < changed(pose_before, pose_after) < 0.1, "moving the elbow slider did not bend the arm"

        # a wrong rodrigues gets readable feedback from check()
        ex, chk = cell_id(ROOT / "lectures" / LECTURE, "# Exercise 03.rodrigues")
        page.evaluate(SET_SOURCE, [ex, WRONG_RODRIGUES])
        page.evaluate(RUN_CELLS, [ex, chk])
        wait_idle(page, 60, expect_all=False)
        feedback = page.evaluate(OUTPUT_TEXT, chk)
        lines = [line.strip() for line in feedback.lower().splitlines() if line.strip()]
        # the same verdicts as check() in this process (the visible cases are the spec's)
        expected = check("03.rodrigues", wrong_rodrigues(), quiet=True)
        n_pass, n_cases = sum(v.passed for v in expected.verdicts), len(expected.verdicts)
        assert lines[0] == f"03.rodrigues: not yet ({n_pass}/{n_cases} cases, 0/2 points)", feedback
        failed = [line for line in lines if line.startswith(("\u2718", "fail"))]
        passed = [line for line in lines if line.startswith(("\u2714", "ok"))]
        assert len(failed) == n_cases - n_pass and len(passed) == n_pass, feedback
        assert "90 deg about z" in failed[0] and "(expected 0, got 1)" in failed[0], feedback
        assert any("zero rotation" in line and "does not carry gradients" in line for line in failed), feedback
        page.screenshot(path=str(shots / "03_feedback.png"))
        print(f"lecture 03 ran in {ran:.0f} s wall")
    finally:
        page.close()


def test_training_lecture_smoke(browser, lab, shots):
    base, home = lab
    page = browser.contexts[0].new_page()
    page.set_viewport_size({"width": 1400, "height": 1000})
    try:
        open_notebook(page, base, TRAINING)
        state = run_all(page, timeout=400)
        page.screenshot(path=str(shots / "training_after_run_all.png"))
        assert not state["errors"], state["errors"]
        assert not state["reprs"], f"stray reprs above figures: {state['reprs']}"
        frames = views(page)
        assert frames.count() >= 1
        png = view_png(page, frames.nth(0))
        (shots / "training_view_first.png").write_bytes(png)
        assert not_blank(png) > 0.03
        assert page.locator(".jp-OutputArea-output img").count() >= 1     # matplotlib curves
    finally:
        page.close()
