"""The figure registry (umbrella.figures.registry) is the one list of the workflow's figures.

* Every .png/.pdf/.gif a rule of the workflow writes (as Snakemake itself parses the
  Snakefile, for config/config.yaml, config/test.yaml and the two studies with rule
  refinement_compare) is a file of a registry figure, with the registry's report caption,
  category, subcategory and labels; and every registry figure is written by a rule.  The
  targets ``all`` and ``benchmarks`` ask for exactly the registry's figures of that target.
* Every entry's draw function is found and drawn through ``registry.draw``; every caption
  file belongs to an entry; docs/outputs.md's table of the registry is the generated one.
"""

import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from umbrella.figures import registry as FIG

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("config/config.yaml", "config/test.yaml", "config/converged.yaml", "config/admissible.yaml")
FIGURE_EXT = (".png", ".pdf", ".gif")

#: parses the workflow once per config (no DAG, no job) and prints, per config, every rule's
#: figure outputs with their report flags, the figure inputs of the targets, and the
#: registry's figures for the config as the Snakefile validated it
PARSE = r"""
import json, sys, tempfile
from pathlib import Path
from snakemake.api import SnakemakeApi
from snakemake.settings.types import ConfigSettings, OutputSettings, ResourceSettings
from umbrella.figures import registry as FIG

root, ext = Path(sys.argv[1]), tuple(sys.argv[2].split(","))
out = {}
for cfg in sys.argv[3:]:
    work = Path(tempfile.mkdtemp())
    (work / "results/tables").mkdir(parents=True)
    (work / "results/tables/runs.parquet").touch()   # refinement.compare_with of two studies
    with SnakemakeApi(OutputSettings(quiet=None)) as api:
        wf = api.workflow(resource_settings=ResourceSettings(cores=1), snakefile=root / "Snakefile",
                          config_settings=ConfigSettings(configfiles=[root / cfg]),
                          workdir=work / "study")._workflow
        rules, targets = {}, {}
        for r in wf.rules:
            outs = []
            for f in r.output:
                if str(f).endswith(ext):
                    rep = f.flags.get("report")
                    outs.append([str(f), None if rep is None else dict(
                        caption=str(Path(rep.caption.get_path_or_uri(True)).resolve()),
                        category=rep.category, subcategory=rep.subcategory, labels=rep.labels)])
            rules[r.name] = outs
            if r.name in ("all", "benchmarks"):
                targets[r.name] = sorted(str(f) for f in r.input if str(f).endswith(ext))
        reg = [dict(name=f.name, kind=f.entry.kind, target=f.entry.target, asked=f.asked,
                    files={k: [p, None if f.entry.caption is None else dict(
                        caption=str((root / "workflow" / f.entry.caption).resolve()),
                        category=f.entry.category, subcategory=f.subcategory, labels=f.labels(k))]
                        for k, p in f.files.items()})
               for f in FIG.figures(wf.config)]
    out[cfg] = dict(rules=rules, targets=targets, registry=reg)
print("PARSED " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def parsed(tmp_path_factory):
    # its study directories (and Snakemake's own temporary ones) in this test's directory
    tmp = tmp_path_factory.mktemp("parse")
    proc = subprocess.run([sys.executable, "-c", PARSE, str(ROOT), ",".join(FIGURE_EXT), *CONFIGS],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "TMPDIR": str(tmp)})
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("PARSED ")]
    assert proc.returncode == 0 and line, proc.stderr[-3000:]
    return json.loads(line[0].split(" ", 1)[1])


@pytest.mark.parametrize("cfg", CONFIGS)
def test_rules_write_exactly_the_registrys_figures(parsed, cfg):
    rules, reg = parsed[cfg]["rules"], parsed[cfg]["registry"]
    written = {path: (rule, flags) for rule, outs in rules.items() for path, flags in outs}
    registered = {path: (f["name"], flags) for f in reg for path, flags in f["files"].values()}
    unregistered = sorted(f"{rule}: {p}" for p, (rule, _) in written.items() if p not in registered)
    assert not unregistered, ("rules write figures the registry does not list (add an entry to "
                              f"umbrella.figures.registry): {unregistered}")
    unwritten = sorted(f"{name}: {p}" for p, (name, _) in registered.items() if p not in written)
    assert not unwritten, f"registry figures no rule writes: {unwritten}"
    for path, (rule, flags) in written.items():
        assert flags == registered[path][1], f"{rule}: {path}: report {flags} != registry {registered[path][1]}"
    names = [f["name"] for f in reg]
    assert len(names) == len(set(names)), names
    if cfg in ("config/config.yaml", "config/test.yaml"):
        # every kind is there (a lost family would otherwise pass unnoticed on both sides)
        assert {f["kind"] for f in reg} == set(FIG.KINDS)
        assert {p[-3:] for p in written} == {"png", "pdf", "gif"}


@pytest.mark.parametrize("cfg", CONFIGS)
def test_targets_ask_for_the_registrys_figures(parsed, cfg):
    reg, targets = parsed[cfg]["registry"], parsed[cfg]["targets"]
    for target in ("all", "benchmarks"):
        want = sorted(p for f in reg if f["target"] == target and f["asked"] for p, _ in f["files"].values())
        assert targets[target] == want, f"rule {target}: {targets[target]} != registry {want}"
    assert len(targets["all"]) > 2 * 20 and len(targets["benchmarks"]) == 4


def test_refinement_compare_names_its_figure_by_the_contact_scene(parsed):
    """Its file: fig3d_jagged_vs_exact.png, or fig3d_jagged_exact_contact.png when the
    contractile sweep's scene has contact (admissible.yaml); no rule without compare_with."""
    def compare(cfg):
        return [p for f in parsed[cfg]["registry"] if f["name"] == "compare/fig3d" for p, _ in f["files"].values()]

    assert compare("config/converged.yaml") == ["results/figures/compare/fig3d_jagged_vs_exact.png"]
    assert compare("config/admissible.yaml") == ["results/figures/compare/fig3d_jagged_exact_contact.png"]
    assert compare("config/config.yaml") == [] and "refinement_compare" not in parsed["config/config.yaml"]["rules"]


def test_every_entry_has_a_draw_function_and_its_captions_exist():
    entries = FIG.entries()
    assert {e.kind for e in entries.values()} == set(FIG.KINDS)
    for name, e in entries.items():
        fn = FIG.draw_function(name)
        assert callable(fn) and next(iter(inspect.signature(fn).parameters)) == "out", name
        assert e.caption is None or (ROOT / "workflow" / e.caption).is_file(), e.caption
    captions = {f"report/{p.name}" for p in (ROOT / "workflow" / "report").glob("*.rst")}
    assert captions == {e.caption for e in entries.values() if e.caption}


def test_a_new_panel_is_a_registry_entry(monkeypatch):
    from umbrella import figures as P

    new = P.Panel("figS3a", "contractile", "Figure S3", "S3a height for each p", P.panels.heatmaps("height_ratio"))
    monkeypatch.setitem(P.PANELS, "figS3a", new)
    e = FIG.entry("figS3a")
    assert (e.kind, e.caption, e.category, e.target) == ("panel", "report/figS3a.rst", "Figure S3", "all")
    assert FIG.draw_function("figS3a") is P.panels.draw_panel


def _contact_table():
    rows = []
    for pt in ("closed", "open"):
        for n in (1000, 2000):
            for d in (0.0625, 0.125, 0.25):
                a = (0.1 if pt == "open" else 0.0) + d / 4 + 100 / n
                rows.append(dict(point=pt, points_per_surface=n, distance=d, alpha_ratio=a, limit=0.05,
                                 baseline_alpha_ratio=-0.5))
    return pd.DataFrame(rows)


def test_draw_goes_through_the_entry(tmp_path):
    """registry.draw writes the entry's file (a drawn PNG, not blank), refuses a missing output
    key or an unknown figure by name, and leaves nothing behind when refused."""
    from PIL import Image

    png = tmp_path / "convergence.png"
    FIG.draw("benchmarks/contact", {"figure": str(png)}, _contact_table())
    img = np.asarray(Image.open(png).convert("L"))
    assert img.shape[0] > 100 and img.shape[1] > 300 and img.min() < 100 and img.max() > 200
    assert len(np.unique(img)) > 20                    # lines, text and ticks, not a blank canvas
    with pytest.raises(ValueError, match="figure 'benchmarks/contact': no output 'figure' given"):
        FIG.draw("benchmarks/contact", {"png": str(tmp_path / "x.png")}, _contact_table())
    with pytest.raises(ValueError, match="unknown figure 'fig9z'; accepted: fig2a"):
        FIG.draw("fig9z", {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["convergence.png"]


def test_outputs_doc_lists_the_registry():
    assert FIG.markdown_table() in (ROOT / "docs" / "outputs.md").read_text(), \
        "regenerate docs/outputs.md's figure table: python -c 'from umbrella.figures.registry import " \
        "markdown_table; print(markdown_table())'"
