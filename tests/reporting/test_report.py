"""The Snakemake HTML report renders in a real browser (headless Chromium) with every figure visible.

How: ``snakemake --report`` writes a self-contained page (a React app; results are embedded as data
URIs in ``var results``). We load a copy of it in headless Chromium with a few lines of script
appended that, after the app has started, either

- open one result in the report's own viewer (``app.setView``), screenshot: the report app works;
- lay every image result out in a fixed grid, screenshot, and check each cell is not blank (pixel
  variance and share of non-white pixels): every figure decodes and shows something;
- record ``naturalWidth`` of every image result and ``--dump-dom``: no image failed to load.

``render_report(workdir)`` + ``check_report_renders(report_html, tmp)`` work on any finished
workflow directory; below they run on (1) a minimal Snakefile of our own, (2) the report rules on
small finished runs in the real formats, and (3) the tiny end-to-end run of the whole workflow
(``tiny_run`` fixture, tests/conftest.py).
"""

from __future__ import annotations

import html as html_lib
import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from testkit import browser

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = browser.CHROMIUM
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Debian's 'chromium' is not installed (setup.sh installs it; apt-get install chromium)",
)
IMAGE_MIMES = ("image/png", "image/jpeg", "image/svg+xml")
CELL_W, CELL_H, GRID_COLS = 440, 330, 3  # 3 x 440 px fits the 1400 px window
VIEWPORT_W = 1400


# --------------------------------------------------------------------------- helpers
def snakemake_cmd(
    workdir: Path, *args: str, snakefile: Path | None = None, configfile: Path | None = None, timeout: int = 600
) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "snakemake", "--directory", str(workdir)]
    if snakefile is not None:
        cmd += ["--snakefile", str(snakefile)]
    if configfile is not None:
        cmd += ["--configfile", str(configfile)]
    return subprocess.run(cmd + list(args), capture_output=True, text=True, timeout=timeout, cwd=workdir)


def render_report(workdir: Path, snakefile: Path | None = None, configfile: Path | None = None) -> Path:
    """``snakemake --report reports/report.html`` in a finished workflow directory (the project's
    Snakefile and the directory's config/config.yaml unless given). ``reports/`` must exist first."""
    workdir = Path(workdir)
    snakefile = snakefile or REPO / "Snakefile"
    if configfile is None and (workdir / "config" / "config.yaml").exists():
        configfile = workdir / "config" / "config.yaml"
    (workdir / "reports").mkdir(exist_ok=True)
    out = workdir / "reports" / "report.html"
    proc = snakemake_cmd(workdir, "--report", str(out), snakefile=snakefile, configfile=configfile)
    assert proc.returncode == 0, f"snakemake --report failed:\n{proc.stderr[-4000:]}"
    assert out.stat().st_size > 10_000
    return out


def _script_var(page: str, script_id: str, name: str):
    """The JSON value of ``var <name> = ...;`` inside ``<script id="<script_id>">``."""
    start = page.index(f'<script id="{script_id}">')
    start = page.index(f"var {name} = ", start) + len(f"var {name} = ")
    end = page.index("</script>", start)
    return json.loads(page[start:end].strip().rstrip(";"))


def report_contents(report_html: Path) -> tuple[dict, dict]:
    """(results, categories) embedded in a Snakemake report: path -> entry (name, mime_type,
    data_uri, caption, ...), and category -> subcategory -> [paths]."""
    page = Path(report_html).read_text()
    return _script_var(page, "results", "results"), _script_var(page, "categories", "categories")


def chromium(args: list[str], tmp: Path, timeout: int = 120) -> subprocess.CompletedProcess:
    """The report's pages are laid out without scrollbars and given 8 s of virtual time."""
    return browser.chromium(["--hide-scrollbars", "--virtual-time-budget=8000", *args], tmp, timeout)


def _with_script(report_html: Path, script: str, out: Path) -> Path:
    """A copy of the report with ``script`` run 300 ms after the page (and the React app) loaded."""
    page = Path(report_html).read_text()
    hook = f"<script>window.addEventListener('load', function () {{ setTimeout(function () {{\n{script}\n}}, 300); }});</script>"
    cut = page.rindex("</body>")
    out.write_text(page[:cut] + hook + page[cut:])
    return out


def screenshot(page: Path, out: Path, tmp: Path, height: int) -> np.ndarray:
    proc = chromium([f"--screenshot={out}", f"--window-size={VIEWPORT_W},{height}", page.as_uri()], tmp)
    assert out.exists(), f"chromium wrote no screenshot:\n{proc.stderr[-2000:]}"
    from PIL import Image

    return np.asarray(Image.open(out).convert("RGB"), dtype=np.float64)


def blankness(pixels: np.ndarray) -> dict:
    """Pixel standard deviation and share of clearly non-white pixels of an RGB array."""
    grey = pixels.mean(axis=2)
    return {"std": float(grey.std()), "non_white": float((grey < 235).mean())}


def is_blank(pixels: np.ndarray) -> bool:
    stats = blankness(pixels)
    return stats["std"] < 8.0 or stats["non_white"] < 0.01


def check_images_not_blank(report_html: Path, images: list[str], tmp: Path) -> dict:
    """Draw every image result from the report's own data URIs in a fixed grid, screenshot it, and
    assert that no cell is blank. Returns the pixel statistics per image."""
    tmp.mkdir(parents=True, exist_ok=True)
    rows = -(-len(images) // GRID_COLS)
    grid = _with_script(
        report_html,
        textwrap.dedent(f"""
        var paths = {json.dumps(images)};
        document.body.innerHTML = "";
        document.body.style.margin = "0"; document.body.style.background = "white";
        paths.forEach(function (p, i) {{
          var img = document.createElement("img");
          img.src = results[p].data_uri;
          img.style = "position:absolute; object-fit:contain; background:white; width:{CELL_W}px; height:{CELL_H}px;"
            + "left:" + ((i % {GRID_COLS}) * {CELL_W}) + "px; top:" + (Math.floor(i / {GRID_COLS}) * {CELL_H}) + "px";
          document.body.appendChild(img);
        }});"""),
        tmp / "grid.html",
    )
    pixels = screenshot(grid, tmp / "grid.png", tmp, height=rows * CELL_H)
    cells = {}
    for i, path in enumerate(images):
        r, c = divmod(i, GRID_COLS)
        cell = pixels[r * CELL_H : (r + 1) * CELL_H, c * CELL_W : (c + 1) * CELL_W]
        cells[path] = blankness(cell)
        assert not is_blank(cell), f"{path} shows blank in the browser: {cells[path]}"
    return cells


def _ink_box(pixels: np.ndarray) -> tuple[int, int]:
    """Height and width of the bounding box of the non-white pixels (0, 0 if none)."""
    ink = pixels.mean(axis=2) < 235
    if not ink.any():
        return 0, 0
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    return int(rows[-1] - rows[0] + 1), int(cols[-1] - cols[0] + 1)


def check_report_renders(report_html: Path, tmp: Path) -> dict:
    """Assert that the report app renders its categories, that every image result loads in the
    browser with a size, that no figure is blank, and that the report's own viewer shows a figure.
    Returns what was checked."""
    tmp.mkdir(parents=True, exist_ok=True)
    results, categories = report_contents(report_html)
    images = [p for p, r in results.items() if r["mime_type"] in IMAGE_MIMES]
    assert images, "the report holds no image"

    # 1. One page load: the app's menu lists every category (read from the rendered DOM inside
    #    <div id="app">, not from the JSON in the page source), and every image decodes in the
    #    browser (naturalWidth, naturalHeight > 0, written into the DOM by the probe).
    probe = _with_script(
        report_html,
        textwrap.dedent(f"""
        var paths = {json.dumps(images)};
        var sizes = {{}};
        var left = paths.length;
        paths.forEach(function (p) {{
          var img = new Image();
          img.onload = function () {{ sizes[p] = [img.naturalWidth, img.naturalHeight]; done(); }};
          img.onerror = function () {{ sizes[p] = [0, 0]; done(); }};
          img.src = results[p].data_uri;
        }});
        function done() {{
          if (--left === 0) {{
            var pre = document.createElement("pre"); pre.id = "image-sizes";
            pre.textContent = JSON.stringify(sizes); document.body.appendChild(pre);
          }}
        }}"""),
        tmp / "probe.html",
    )
    dom = chromium(["--dump-dom", probe.as_uri()], tmp).stdout
    assert '<div id="app">' in dom, "chromium returned no DOM"
    app_start = dom.index('<div id="app">')
    app_dom = dom[app_start : dom.index("<script", app_start)]
    for category in categories:
        assert html_lib.escape(category) in app_dom, f"category {category!r} not rendered by the report app"
    match = re.search(r'<pre id="image-sizes">(.*?)</pre>', dom, re.S)
    assert match, "the image probe did not finish"
    sizes = json.loads(html_lib.unescape(match.group(1)))
    failed = [p for p in images if not (sizes.get(p) and min(sizes[p]) > 0)]
    assert not failed, f"images that do not load in the browser: {failed}"

    # 2. No figure is blank.
    cells = check_images_not_blank(report_html, images, tmp)

    # 3. The report's own viewer shows the first figure: right of the navbar, the non-white pixels
    #    span at least half of the image (or of the visible area, for an image larger than it).
    first = images[0]
    view = _with_script(
        report_html,
        f"var p = {json.dumps(first)};\n"
        "app.setView({content: 'img', contentPath: results[p].data_uri, resultPath: p});",
        tmp / "view.html",
    )
    height = 1000
    content = screenshot(view, tmp / "view.png", tmp, height=height)[:, 320:]
    box_h, box_w = _ink_box(content)
    nat_w, nat_h = sizes[first]
    assert box_h >= 0.5 * min(nat_h, height - 40) and box_w >= 0.5 * min(nat_w, content.shape[1] - 40), (
        f"the report viewer does not show {first}: ink box {box_w} x {box_h} px, image {nat_w} x {nat_h} px"
    )
    return {"images": images, "categories": categories, "cells": cells, "sizes": sizes}


# --------------------------------------------------------------------------- tests
MINIMAL_SNAKEFILE = """
report: "workflow.rst"

rule all:
    input:
        "reports/figures/wave.png",
        "reports/tables/numbers.html",


rule plot_wave:
    output:
        png=report("reports/figures/wave.png", caption="wave.rst", category="Figures"),
    log:
        "logs/plot_wave.log",
    run:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
        x = np.linspace(0, 6.3, 200)
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.plot(x, np.sin(x), lw=3)
        fig.savefig(output.png, dpi=80)


rule make_numbers:
    output:
        html=report("reports/tables/numbers.html", caption="wave.rst", category="Tables"),
    log:
        "logs/make_numbers.log",
    run:
        open(output.html, "w").write("<table><tr><td>1.0</td></tr></table>")
"""


def _white_png_uri(width: int = 320, height: int = 240) -> str:
    import base64
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (width, height), "white").save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


@needs_chromium
def test_minimal_report_renders_and_a_blank_figure_is_caught(tmp_path):
    workdir = tmp_path / "wf"
    workdir.mkdir()
    (workdir / "Snakefile").write_text(MINIMAL_SNAKEFILE)
    (workdir / "workflow.rst").write_text("A minimal workflow.\n")
    (workdir / "wave.rst").write_text("One period of a sine wave.\n")
    proc = snakemake_cmd(workdir, "--cores", "1", snakefile=workdir / "Snakefile")
    assert proc.returncode == 0, proc.stderr[-3000:]
    report_html = render_report(workdir, snakefile=workdir / "Snakefile")
    checked = check_report_renders(report_html, tmp_path / "check")
    assert checked["images"] == ["reports/figures/wave.png"]
    assert set(checked["categories"]) == {"Figures", "Tables"}
    assert checked["sizes"]["reports/figures/wave.png"] == [320, 240]  # 4 x 3 in at 80 dpi
    # The same report with the figure swapped for a white image must fail the check: it can tell.
    results, _ = report_contents(report_html)
    page = report_html.read_text().replace(results["reports/figures/wave.png"]["data_uri"], _white_png_uri())
    blank_html = tmp_path / "blank_report.html"
    blank_html.write_text(page)
    with pytest.raises(AssertionError, match="blank"):
        check_images_not_blank(blank_html, ["reports/figures/wave.png"], tmp_path / "blank-check")


REPORT_ONLY_SNAKEFILE = f'''
# The project's report rules (with the rule files they read globals from) on finished runs already
# in results/; uncertainty.variants is empty, so the HITL rules have nothing to do here.
configfile: "config.yaml"
report: "{REPO}/workflow/report/workflow.rst"
include: "{REPO}/rules/common.smk"
include: "{REPO}/rules/tracking.smk"
include: "{REPO}/rules/hitl.smk"
include: "{REPO}/rules/report.smk"
rule all:
    input: final_targets()
    default_target: True
'''


@pytest.mark.slow  # a snakemake run of the four report rules, the report and Chromium: ~30 s
@needs_chromium
def test_report_rules_on_finished_runs(tmp_path):
    """make_tables, plot_ablation, plot_training_curves and plot_trajectories on small runs in the
    real formats; every output lands in the report under a category with its caption."""
    from testkit.reporting import write_fake_runs

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    variants, seeds = cfg["report"]["trajectory"]["variants"], [0, 1]  # the trajectory figure's methods
    workdir = write_fake_runs(tmp_path / "wd", variants, seeds)
    cfg["variants"] = {v: {**cfg["variants"][v], "stages": []} for v in variants}  # no HITL, no streaming
    cfg["seeds"] = seeds
    cfg["report"]["trajectory"]["n_scans"] = 2
    (workdir / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    (workdir / "Snakefile").write_text(REPORT_ONLY_SNAKEFILE)
    proc = snakemake_cmd(workdir, "--cores", "2", snakefile=workdir / "Snakefile")
    assert proc.returncode == 0, proc.stderr[-4000:]
    report_html = render_report(workdir, snakefile=workdir / "Snakefile", configfile=workdir / "config.yaml")
    results, categories = report_contents(report_html)
    for name in ["table1", "table2", "tusrec"]:
        for ext in ["html", "csv", "md", "tex"]:
            assert f"reports/tables/{name}.{ext}" in results
    for fig in ["ablation", "training_curves", "trajectories"]:
        assert f"reports/figures/{fig}.png" in results
        assert (workdir / "reports" / "figures" / f"{fig}.pdf").stat().st_size > 1000
    assert {"Accuracy", "Training"} <= set(categories)
    assert "This project fills the DR column with FDR / 100" in results["reports/tables/table1.html"]["caption"]
    for path, entry in results.items():
        assert len(entry["caption"]) > 100, f"{path} has no caption"
    check_report_renders(report_html, tmp_path / "check")


@pytest.mark.slow
@needs_chromium
def test_tiny_run_report_renders_every_figure(tiny_run, tmp_path):
    """The report of the tiny end-to-end run holds every figure and table under reports/ and renders."""
    report_html = render_report(tiny_run)
    results, categories = report_contents(report_html)
    on_disk = sorted(
        str(p.relative_to(tiny_run))
        for p in (tiny_run / "reports").rglob("*")
        if p.suffix in {".png", ".csv", ".html"} and p.name != "report.html"
    )
    missing = [p for p in on_disk if p not in results]
    assert not missing, f"files under reports/ that are not in the report: {missing}"
    for path, entry in results.items():
        assert entry["caption"].strip(), f"{path} has no caption"
    check_report_renders(report_html, tmp_path / "check")
