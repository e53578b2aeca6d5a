"""umbrella.pipeline.smk: the few readings of Snakemake's internals, checked under a real snakemake.

Each function of umbrella.pipeline.smk reads an undocumented attribute of Snakemake's ``workflow``
object.  These tests run the installed snakemake on a three-rule Snakefile that records what
each function returns, at parse time and in ``onstart``, and compare it with what the command
line asked for.  On another Snakemake version the first test fails until someone has re-run
these and updated ``umbrella.pipeline.smk.VERIFIED_VERSION``.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from umbrella.pipeline import smk as SMK

SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
PROBE = '''
import json
from umbrella.pipeline import smk as SMK

_files, _over = SMK.config_sources(workflow)
_probe = dict(files=[str(f) for f in _files], overrides=_over, conda=SMK.deploys_with(workflow, "conda"),
              apptainer=SMK.deploys_with(workflow, "apptainer"))
with open(config.get("probe", "parse.json"), "w") as fh:
    json.dump(_probe, fh)


rule all:
    input:
        "b.txt",


rule a:
    output:
        "a.txt",
    shell:
        "touch {output}"


rule b:
    input:
        "a.txt",
    output:
        "b.txt",
    shell:
        "touch {output}"


onstart:
    with open("onstart.json", "w") as fh:
        json.dump(dict(planned=sorted(SMK.planned_rules(workflow)), here=SMK.runs_jobs_here(workflow)), fh)
'''


@pytest.fixture()
def probe(tmp_path):
    (tmp_path / "Snakefile").write_text(PROBE)

    def run(*args):
        p = subprocess.run([SNAKEMAKE, "--cores", "1", *args], cwd=tmp_path, capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 0, (p.stdout + p.stderr)[-3000:]
        return lambda name: json.loads((tmp_path / name).read_text())

    return tmp_path, run


def test_verified_version_is_installed():
    import snakemake

    assert snakemake.__version__ == SMK.VERIFIED_VERSION, (
        f"snakemake {snakemake.__version__} is installed; umbrella.pipeline.smk was checked against "
        f"{SMK.VERIFIED_VERSION}: run tests/test_smk_internals.py and update VERIFIED_VERSION")


def test_config_sources_are_the_command_lines(probe):
    tmp, run = probe
    (tmp / "c1.yaml").write_text("k: 1\n")
    (tmp / "c2.yaml").write_text("m: 2\n")
    read = run("--configfile", "c1.yaml", "c2.yaml", "--config", "xx=1", "nested={a: 1}", "probe=p.json", "-n")
    got = read("p.json")
    assert [Path(f).resolve() for f in got["files"]] == [tmp / "c1.yaml", tmp / "c2.yaml"]
    # as Snakemake parsed them: a top-level value typed, a nested one kept as a string
    # (which is why umbrella.study.config.load reads them again)
    assert got["overrides"] == {"xx": 1, "nested": {"a": "1"}, "probe": "p.json"}
    assert not got["conda"] and not got["apptainer"]
    assert run("-n")("parse.json")["files"] == [] and run("-n")("parse.json")["overrides"] == {}


def test_deployment_method_is_the_sdm_option(probe):
    _, run = probe
    got = run("-n", "--sdm", "conda", "--config", "probe=c.json")("c.json")
    assert got["conda"] and not got["apptainer"]


def test_planned_rules_and_local_execution_in_onstart(probe):
    tmp, run = probe
    read = run()
    assert read("onstart.json") == {"planned": ["a", "all", "b"], "here": True}
    (tmp / "b.txt").unlink()                       # a.txt is there: only b (and all) run
    assert run()("onstart.json") == {"planned": ["all", "b"], "here": True}
    (tmp / "b.txt").unlink()
    assert run("--touch")("onstart.json")["here"] is False   # --touch runs no job
