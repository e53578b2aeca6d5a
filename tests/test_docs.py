"""The documentation states what the code defines, and its links lead somewhere.

Checked against the single sources of each fact, never against copied text:

* docs/outputs.md lists exactly the table columns of ``umbrella.study.tables`` (the run and fit
  tables as ``markdown_table`` renders them; the summary's keys and statistics in its own
  section);
* docs/extending.md's "Layout of the code" names every module of workflow/umbrella, every rule file
  and every script that exists;
* config/README.md explains every section and key of workflow/schemas/config.schema.yaml;
* every relative link in README.md, config/README.md and docs/*.md names an existing file
  and, with ``#anchor``, an existing heading of it;
* README keeps the two documented commands, and stays a short house plan (the issue's
  ~8,000 characters).
"""
import re
from pathlib import Path

import pytest
import yaml

from umbrella.solve import options
from umbrella.study import config as C
from umbrella.study.tables import (
    FIT_COLUMNS, RUN_COLUMNS, SUMMARY_KEYS, SUMMARY_STATS, markdown_table, summary_columns
)

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
OUTPUTS = (ROOT / "docs" / "outputs.md").read_text()
CONFIG_README = (ROOT / "config" / "README.md").read_text()
EXTENDING = (ROOT / "docs" / "extending.md").read_text()
SCHEMA = C.schema()   # the YAML file with the solver options it is completed with
DOCS = [ROOT / "README.md", ROOT / "config" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# Pages written in parallel on other branches (issues 14, 15, 17, 18): a link to one of
# them is checked once it exists.  Empty this set once they are all merged.
PENDING = {"docs/robustness.md"}


def section(text, heading):
    """The text under the Markdown heading that starts with ``heading``, up to the next one
    of the same or a higher level."""
    m = re.search(rf"^(#+) {re.escape(heading)}.*$", text, re.M)
    assert m, f"no heading {heading!r}"
    level = len(m.group(1))
    end = re.compile(rf"^#{{1,{level}}} ", re.M).search(text, m.end())
    return text[m.end():end.start() if end else len(text)]


def test_outputs_lists_the_run_and_fit_columns():
    assert markdown_table(RUN_COLUMNS) in section(OUTPUTS, "`results/tables/runs.parquet`")
    assert markdown_table(FIT_COLUMNS) in section(OUTPUTS, "`results/tables/closure_fit.parquet`")


def test_outputs_lists_the_summary_columns():
    text = section(OUTPUTS, "`results/tables/summary.parquet`")
    named = set(re.findall(r"[a-zA-Z0-9_]+", text))
    assert "`<name>_mean`" in text and "`<name>_std`" in text
    stats = [c.rsplit("_", 1)[0] for c in summary_columns() if c.endswith(("_mean", "_std"))]
    assert sorted(set(stats)) == sorted(SUMMARY_STATS)
    missing = [n for n in (*SUMMARY_KEYS, *SUMMARY_STATS, "n", "n_converged") if n not in named]
    assert not missing, f"docs/outputs.md summary section lacks {missing}"


def _brace_expand(text):
    """``bench_{mesh,solve}`` -> ``bench_mesh bench_solve`` (as the layout abbreviates)."""
    return re.sub(r"(\w*)\{([\w,]+)\}", lambda m: " ".join(m.group(1) + p for p in m.group(2).split(",")),
                  text)


def test_layout_names_every_module_rule_file_and_script():
    layout = _brace_expand(section(EXTENDING, "Layout of the code"))
    words = set(re.findall(r"[\w.]+", layout))
    wf = ROOT / "workflow"
    pkg = [p for p in (wf / "umbrella").rglob("*") if "__pycache__" not in p.parts]
    wanted = ([p.name for p in pkg if p.suffix == ".py" and p.name != "__init__.py"]
              + [p.name + "/" for p in pkg if p.is_dir()]
              + [p.stem for p in (wf / "rules").glob("*.smk")]
              + [p.stem for p in (wf / "scripts").glob("*.py")])
    missing = [w for w in wanted if w.rstrip("/") not in words and w not in layout]
    assert not missing, f"docs/extending.md 'Layout of the code' does not name {missing}"


def _schema_keys():
    """(section, key) for every key a config can hold: top-level sections, their
    properties, a sweep's and a scene's properties and each scene effect's options."""
    props = SCHEMA["properties"]
    out = [(name, None) for name in props]
    for name, sub in props.items():
        for key in sub.get("properties", {}):
            out.append((name, key))
    for name in ("sweeps", "scenes"):
        entry = props[name]["additionalProperties"]
        for key, sub in entry["properties"].items():
            out.append((name, key))
            for inner in sub.get("properties", {}):
                out.append((name, inner))
    return out


@pytest.mark.parametrize("where,key", _schema_keys(), ids=lambda v: str(v))
def test_config_readme_explains_every_schema_key(where, key):
    text = section(CONFIG_README, f"`{where}`")
    if key is not None:
        assert re.search(rf"`{re.escape(key)}\b", text), \
            f"config/README.md section `{where}` does not explain key {key!r}"


def _slug(heading):
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def _links():
    for page in DOCS:
        text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if not re.match(r"[a-z]+:", target):
                yield page, target


@pytest.mark.parametrize("page,target", list(_links()),
                         ids=lambda v: v.relative_to(ROOT).as_posix() if isinstance(v, Path) else v)
def test_links_lead_to_existing_files_and_headings(page, target):
    path, _, anchor = target.partition("#")
    dest = (page.parent / path).resolve() if path else page
    rel = dest.relative_to(ROOT).as_posix() if dest.is_relative_to(ROOT) else str(dest)
    if not dest.exists() and rel in PENDING:
        pytest.skip(f"{rel} is being written on another branch")
    assert dest.exists(), f"{page.relative_to(ROOT)}: link to missing {target}"
    if anchor:
        headings = re.findall(r"^#+ (.*)$", dest.read_text(), re.M)
        assert anchor in {_slug(h) for h in headings}, \
            f"{page.relative_to(ROOT)}: no heading #{anchor} in {rel}"


def test_readme_keeps_the_two_commands_and_stays_short():
    assert "bash setup.sh && . .venv/bin/activate && snakemake --cores 2" in README
    assert "bash tests/run_all.sh" in README and (ROOT / "tests" / "run_all.sh").exists()
    assert len(README) <= 8000, f"README is {len(README)} characters; details belong in docs/"


def test_solver_options_table_is_the_declared_options():
    """docs/solver.md's options table is umbrella.solve.options.markdown(), pasted: it says
    what the one declaration says (rerun markdown() and paste it when an option changes)."""
    doc = (ROOT / "docs" / "solver.md").read_text()
    start = doc.index("<!-- options table: generated by umbrella.solve.options.markdown() -->")
    end = doc.index("<!-- end of options table -->")
    table = doc[start:end].split("\n", 1)[1].strip()
    assert table == options.markdown()

