"""Config edge cases of issue 15, each through the real ``snakemake -n`` command line:
it either does what a user expects or stops before any job with an error naming
the key (or file) and what is accepted (docs/robustness.md).
"""

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from umbrella.study import config as C

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))

SWEEP = "{cut: linear, angle: [30], p: [1.0], lambda0: [0.8], lambdaR: [0.9]}"


def dry(tmp_path, text, *extra, name="config.yaml", timeout=120):
    """``snakemake -n`` with a config file of ``text``; (returncode, output, files written)."""
    cfgfile = tmp_path / name
    cfgfile.write_text(text)
    work = tmp_path / "work"
    t0 = time.perf_counter()
    proc = subprocess.run([SNAKEMAKE, "-n", "--cores", "1", "--directory", str(work),
                           "--configfile", str(cfgfile), *extra], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)
    written = [p for p in work.rglob("*") if p.is_file() and ".snakemake" not in p.parts] \
        if work.exists() else []
    return proc.returncode, proc.stdout + proc.stderr, written, time.perf_counter() - t0


def refused(tmp_path, text, *needles, extra=(), name="config.yaml"):
    rc, out, written, _ = dry(tmp_path, text, *extra, name=name)
    assert rc != 0, out
    assert "invalid config" in out, out[-3000:]
    for n in needles:
        assert n in out, f"{n!r} not in snakemake output:\n{out[-3000:]}"
    assert written == []
    return out


def refused_here(text, *needles):
    """The same check without Snakemake (C.load, what the Snakefile calls): for the
    variants of a case that one ``snakemake -n`` test already covers."""
    with pytest.raises(C.ConfigError) as ei:
        C.load(None, yaml.safe_load(text))
    for n in needles:
        assert n in str(ei.value), f"{n!r} not in {ei.value}"


def jobs(out):
    """Job counts of a dry run's table: {rule: n}."""
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+(\d+)$", out, re.M)}


# ----------------------------------------------------------------------------- YAML

def test_duplicate_yaml_key_is_refused(tmp_path):
    """sweeps: {a: ..., a: ...} -- YAML keeps the last silently; refused, naming both lines."""
    refused(tmp_path, f"sweeps:\n  a: {SWEEP}\n  a: {SWEEP.replace('[30]', '[45]')}\n",
            "config.yaml", "sweeps.a", "given twice (lines 2 and 3)", "each key once")


def test_duplicate_key_deeper_is_refused(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text(f"relax:\n  force_tol: 1.0e-6\n  force_tol: 1.0e-8\nsweeps:\n  a: {SWEEP}\n")
    with pytest.raises(C.ConfigError, match=r"c\.yaml: relax\.force_tol: .*given twice \(lines 2 and 3\)"):
        C.load(None, {}, files=[path])


def test_yaml_merge_key_may_be_overridden(tmp_path):
    """`<<: *base` then a key of its own is YAML's override, not a duplicate."""
    text = ("base: &b {cut: linear, angle: [30], p: [1.0], lambda0: [0.8], lambdaR: [0.9]}\n")
    path = tmp_path / "m.yaml"
    path.write_text(text + "s: {<<: *b, angle: [45]}\n")
    assert C.load_yaml(path)["s"]["angle"] == [45]


def _bomb(levels=9, width=9):
    lines = ["  a0: &a0 [" + ", ".join(["1"] * width) + "]"]
    for i in range(1, levels + 1):
        lines.append(f"  a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("section", ["benchmarks", "nosuchkey"])
def test_alias_bomb_is_refused_quickly(tmp_path, section):
    """A ~600-byte file standing for 9^10 values: refused in seconds (it hung before)."""
    text = f"sweeps:\n  s: {SWEEP}\n{section}:\n" + _bomb()
    assert len(text) < 800
    t0 = time.perf_counter()
    with pytest.raises(C.ConfigError, match=rf"{section}\.a9.*more than {C.MAX_VALUES} values"):
        (tmp_path / "b.yaml").write_text(text)
        C.load_yaml(tmp_path / "b.yaml")
    assert time.perf_counter() - t0 < 10
    rc, out, written, wall = dry(tmp_path, text, timeout=100)
    assert rc != 0 and f"{section}.a9" in out and "aliases" in out, out[-2000:]
    assert written == [] and wall < 90


def test_small_aliases_are_fine(tmp_path):
    text = ("grid: &g [0.8, 0.85]\nsweeps:\n  s: {cut: linear, angle: [30], p: [1.0], lambda0: *g, "
            "lambdaR: *g}\n")
    rc, out, _, _ = dry(tmp_path, text)
    assert rc != 0 and "unknown key 'grid'" in out        # aliases work; the anchor key is unknown
    text = "sweeps:\n  s: &s {cut: linear, angle: [30], p: [1.0], lambda0: [0.8], lambdaR: [0.9]}\n  t: *s\n"
    rc, out, _, _ = dry(tmp_path, text)
    assert rc == 0, out[-2000:]
    assert jobs(out)["relax"] == 1                       # two sweeps, one run


# ----------------------------------------------------------------------------- list values

def test_duplicate_list_values_are_one_run(tmp_path):
    """angle: [30, 30, 90] is two runs, and the closure fit gets two (not three)."""
    text = ("sweeps:\n  angles: {cut: linear, angle: [30, 30, 90], p: [2.0], lambda0: [0.875], "
            "lambdaR: [0.95, 0.95]}\nfigures: {angles: angles}\n")
    rc, out, written, _ = dry(tmp_path, text)
    assert rc == 0, out[-3000:]
    assert jobs(out)["relax"] == 2 and jobs(out)["cut_mesh"] == 2
    assert "sweeps.angles.angle: 30 is listed twice; it is one run" in out
    assert "sweeps.angles.lambdaR: 0.95 is listed twice" in out
    cfg = C.load(None, yaml.safe_load(text))
    assert cfg["sweeps"]["angles"]["angle"] == [30, 90]
    assert len(C.runs_of_sweep(cfg["sweeps"]["angles"])) == 2   # what closure_fit's params get


def test_uncut_angles_are_one_run():
    """cut: none ignores the angle: two angles are one uncut run per point."""
    cfg = C.load(None, {"sweeps": {"u": {"cut": "none", "angle": [30, 90], "p": [1.0], "lambda0": [0.8],
                                         "lambdaR": [0.9]}}})
    assert [r["angle"] for r in C.all_runs(cfg)] == ["0"]


def test_values_with_one_spelling_are_refused(tmp_path):
    """0.825 and 0.8250000001 would silently be one job (one path)."""
    sweep = SWEEP.replace("lambda0: [0.8]", "lambda0: [0.825, 0.8250000001]")
    refused(tmp_path, f"sweeps:\n  s: {sweep}\n", "sweeps.s.lambda0[1]", "both spelled 0.825",
            "one run")
    refused_here(f"sweeps:\n  s: {SWEEP.replace('[30]', '[30, 30.0000000001]')}\n",
                 "sweeps.s.angle[1]", "both spelled 30")
    refused_here(f"sweeps:\n  a: {SWEEP}\n  b: {SWEEP.replace('[0.8]', '[0.8000000001]')}\n",
                 "sweeps.b.lambda0[0]", "sweeps.a.lambda0[0]", "both spelled 0.8")


# ----------------------------------------------------------------------------- --config

def test_nested_config_values_are_typed(tmp_path):
    """The documented `--config export='{vtu: true}'` (and relax/mesh values) work."""
    text = f"sweeps:\n  s: {SWEEP}\n"
    rc, out, written, _ = dry(tmp_path, text, "--config", "export={vtu: true}",
                              "relax={force_tol: 1e-7, max_iter: 50}", "mesh={points_per_surface: 500}")
    assert rc == 0, out[-3000:]
    assert jobs(out)["export_vtu"] == 1 and written == []
    cfg = C.load(None, {"sweeps": yaml.safe_load(f"s: {SWEEP}"), "export": {"vtu": "true"},
                        "relax": {"force_tol": "1e-7", "max_iter": "50"}},
                 overrides={"export": {"vtu": "true"}, "relax": {"force_tol": "1e-7", "max_iter": "50"}})
    assert cfg["export"]["vtu"] is True and cfg["relax"]["force_tol"] == 1e-7
    assert cfg["relax"]["max_iter"] == 50


def test_nested_config_values_are_still_validated():
    with pytest.raises(C.ConfigError, match=r"export\.vtu: 'maybe' is not of type 'boolean'"):
        C.load(None, {"sweeps": yaml.safe_load(f"s: {SWEEP}")}, overrides={"export": {"vtu": "maybe"}})


# ----------------------------------------------------------------------------- figures

def test_figure_with_wrong_cut_is_refused(tmp_path):
    """figures.angles on a spiral-only sweep crashed in min() at DAG time; figures.contractile
    on an uncut sweep crashed after the relaxations."""
    def text(fig, cut):
        return f"sweeps:\n  s: {SWEEP.replace('linear', cut)}\nfigures: {{{fig}: s}}\n"

    refused(tmp_path, text("angles", "spiral"), "figures.angles", "'s'", "cut linear or [linear, spiral]")
    refused_here(text("angles", "none"), "figures.angles", "cut linear or [linear, spiral]")
    refused_here(text("contractile", "none"), "figures.contractile", "(first) cut is linear")
    refused_here(text("spiral", "linear"), "figures.spiral", "(first) cut is spiral")


def test_figure_points_outside_their_sweep_are_refused(tmp_path):
    """figures.example / marked outside the contractile sweep scheduled runs in no table."""
    text = f"sweeps:\n  s: {SWEEP}\nfigures: {{contractile: s, example: [0.8, 0.9, 2.0]}}\n"
    refused(tmp_path, text, "figures.example", "not a run of sweep 's'", "lambda0 in [0.8]", "p in [1.0]")
    refused_here(f"sweeps:\n  s: {SWEEP}\nfigures: {{contractile: s, example: [0.8, 0.9, 1.0], "
                 "marked: [[0.8, 0.9], [0.7, 0.9]]}\n", "figures.marked[1]", "not a point of sweep 's'")


def test_figure_points_inside_their_sweep_pass():
    C.load(None, yaml.safe_load(f"sweeps:\n  s: {SWEEP}\nfigures: {{contractile: s, example: "
                                "[0.8, 0.9, 1.0], marked: [[0.8, 0.9]]}\n"))


# ----------------------------------------------------------------------------- names

def test_long_sweep_name_in_json_is_refused(tmp_path):
    """5000 characters: refused naming the limit (JSON: YAML refuses keys over 1024
    characters itself, see test_long_yaml_key_is_snakemakes_error)."""
    cfg = {"sweeps": {"s" * 5000: yaml.safe_load(SWEEP)}}
    out = refused(tmp_path, json.dumps(cfg), "sweeps: name 'sssss", "5000 characters", "too long",
                  f"at most {C.NAME_MAX_BYTES - len('_trajectory.png')} bytes", name="config.json")
    assert "tab indentation" not in out


def test_long_scene_name_is_refused(tmp_path):
    """300 characters: refused before any mesh is built (it failed after, file name too long)."""
    name = "x" * 300
    text = f"scenes:\n  {name}: {{}}\nsweeps:\n  s: {SWEEP.replace('{cut', '{scene: ' + name + ', cut')}\n"
    refused(tmp_path, text, "scenes: name 'xxxx", "300 characters", f"at most {C.NAME_MAX_BYTES} bytes")


def test_longest_accepted_names_pass():
    name = "x" * C.NAME_MAX_BYTES
    sweep = "y" * (C.NAME_MAX_BYTES - len("_trajectory.png"))
    C.load(None, yaml.safe_load(f"scenes:\n  {name}: {{}}\nsweeps:\n  {sweep}: "
                                f"{SWEEP.replace('{cut', '{scene: ' + name + ', cut')}\n"))
    refused_here(f"sweeps:\n  {sweep}z: {SWEEP}\n", "too long")


def test_sweep_name_is_a_file_name():
    refused_here(f"sweeps:\n  ../up: {SWEEP}\n", "sweeps", "'../up'", "letters, digits")


def test_long_yaml_key_is_snakemakes_error(tmp_path):
    """YAML itself refuses a plain key over 1024 characters; Snakemake reads --configfile
    before the Snakefile and says 'not valid JSON or YAML' (docs/robustness.md)."""
    rc, out, written, _ = dry(tmp_path, f"sweeps:\n  {'s' * 5000}: {SWEEP}\n")
    assert rc != 0 and "not valid JSON or YAML" in out and written == []


# ----------------------------------------------------------------------------- size and names

def _huge_sweep(meshes=100):
    """310 list values: 100 angles x 100 p x 100 lambda0 x 10 lambdaR x `meshes` (100) replicates."""
    return {"cut": "linear", "angle": [1.0 + i for i in range(100)], "meshes": meshes,
            "p": [0.5 + i / 100 for i in range(100)], "lambda0": [0.5 + i / 1000 for i in range(100)],
            "lambdaR": [0.9 + i / 100 for i in range(10)]}


def test_run_count_is_capped_before_expansion(tmp_path):
    """Issue 31: 310 list values multiplying to 1e9 runs ended in a MemoryError at 2.7 GB;
    now the product of the list lengths is refused, with the count and its cost, before
    one run key is built (the allocation peak stays far below what 21,000 keys would take)."""
    import tracemalloc

    cfg = {"sweeps": {"huge": _huge_sweep()}}
    assert C.sweep_size(cfg["sweeps"]["huge"]) == 10**9
    tracemalloc.start()
    try:
        with pytest.raises(C.ConfigError) as err:
            C.load(None, cfg)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20e6, peak
    msg = str(err.value)
    assert "1,000,000,000 runs (huge: 1,000,000,000" in msg and "max_runs = 20000" in msg
    assert f"~{10**9 * C.DRY_RUN_S_PER_RUN / 60:,.0f} min" in msg
    out = refused(tmp_path, json.dumps(cfg), "sweeps: the sweeps ask for 1,000,000,000 runs",
                  "accepted: at most max_runs = 20000", name="huge.json")
    assert "MemoryError" not in out


def test_run_count_counts_shared_points_once():
    """Two copies of one 12,000-run sweep ask for 24,000 grid points but 12,000 runs: accepted
    (the cap is on runs); a third, disjoint sweep makes 24,000 runs, refused; max_runs raises
    the cap, to the run."""
    sw = {**_huge_sweep(meshes=1), "angle": [30.0, 60.0], "p": [1.0, 2.0, 3.0],
          "lambdaR": [0.9 + i / 1000 for i in range(20)]}
    assert C.sweep_size(sw) == 12_000
    cfg = C.load(None, {"sweeps": {"a": dict(sw), "b": dict(sw)}})
    assert len(C.all_runs(cfg)) == 12_000
    three = {"sweeps": {"a": dict(sw), "b": dict(sw), "c": {**sw, "angle": [45.0, 75.0]}}}
    with pytest.raises(C.ConfigError, match=r"36,000 runs \(a: 12,000, b: 12,000, c: 12,000; more than 20,000"):
        C.load(None, copy_of(three))
    assert len(C.all_runs(C.load(None, {**copy_of(three), "max_runs": 24_000}))) == 24_000
    with pytest.raises(C.ConfigError, match="more than 23,999"):
        C.load(None, {**copy_of(three), "max_runs": 23_999})


def copy_of(cfg):
    return json.loads(json.dumps(cfg))


@pytest.mark.parametrize("section", ["sweeps", "scenes"])
def test_names_are_matched_in_full(tmp_path, section):
    """A name ending in a newline passed the schema's "^[A-Za-z0-9_]+$" (Python's `$`
    matches before a final newline); names are now matched in full, as JSON Schema means."""
    sweep = json.loads(json.dumps(yaml.safe_load(SWEEP)))
    cfg = ({"sweeps": {"a\n": sweep}} if section == "sweeps"
           else {"scenes": {"a\n": {}}, "sweeps": {"s": {**sweep, "scene": "a\n"}}})
    refused(tmp_path, json.dumps(cfg), f"{section}: name 'a\\n' is not accepted", name="nl.json")
    ok = json.loads(json.dumps(cfg).replace("a\\n", "a_1"))
    C.load(None, ok)


def test_conda_deployment_is_refused_before_any_job(tmp_path):
    """workflow/envs/umbrella.yaml is for --lint only (it does not install this package):
    --sdm conda would run jobs that cannot import umbrella, so it is refused up front."""
    text = f"sweeps: {{s: {SWEEP}}}\n"
    rc, out, written, _ = dry(tmp_path, text, "--sdm", "conda")
    assert rc != 0, out
    assert "--software-deployment-method conda is not supported" in out, out[-3000:]
    assert written == []
