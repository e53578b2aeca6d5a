"""No documented feature untested: every command the docs give, every config key and every rule.

The class of bug (issue 29): `export: {ply: true}` was documented, its rule scheduled 74 jobs,
and each would have failed on a module that never existed, because no test ran the rule.

* Commands: every command line in a code block of README.md, config/README.md and docs/*.md
  (``bash``/``sh`` blocks, and lines starting with a known program in untagged blocks) is
  exercised.  Each distinct ``snakemake`` command is dry-run here, from an empty temporary
  directory (``--cores``, ``-n``, ``--quiet`` and ``--directory`` do not make a command
  distinct; documented example file names map to real ones, PLACEHOLDERS).  ``--report``
  needs a finished study: CI makes the report of its tiny study (tests/run_all.sh).  Any
  other command (``bash setup.sh``, ``python -m umbrella.study.tables ...``) must be run by CI
  (.ci/run, tests/run_all.sh) or, for a module, by a test (``"-m", "module"``).  A command
  of an unknown program fails until this file learns how it is exercised.
* Config keys: every key of workflow/schemas/config.schema.yaml is read by the workflow's
  code (its name occurs there) and named by a test or a test config (config/test.yaml, a
  test's study) -- set, validated or read.
* Rules: every rule of the workflow (``snakemake --list-rules`` under each config/*.yaml) is
  planned from scratch by a study that a test or CI runs end to end: CI's tiny study
  (config/test.yaml, run by tests/run_all.sh and checked by tests/check_outputs.py) or a
  test's own study (STUDIES; tests/test_documented_studies.py holds those of rules no other
  test runs).  The two rules that cannot be tiny (``bench_study_wall`` times the shipped
  study, the ``benchmarks`` summary reads it) are listed in DRY_RUN_ONLY with the documented
  command that plans them (dry-run above); an entry there that is not planned by it, or that
  a study now runs, fails.

A rule, key or command added without a test fails here with its name and what to add.
"""

import importlib.util
import re
import shlex
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
PAGES = [ROOT / "README.md", ROOT / "config" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CI = [ROOT / ".ci" / "run", ROOT / "tests" / "run_all.sh"]
#: names the docs use for "your file" -> a real one that stands for it
PLACEHOLDERS = {"my_study.yaml": "config/test.yaml"}
PROGRAMS = {"snakemake", "python", "python3", "bash", "sudo"}
SHELL_STATE = {".", "source", "cd", "export"}
#: tests that run a study of their own end to end: file -> the module-level config dict it runs
#: (and, if the module has NAME_TARGETS, the targets it asks for)
STUDIES = {"tests/test_export.py": "STUDY", "tests/test_workflow.py": "TINY",
           "tests/test_documented_studies.py": "STUDY"}
#: rules no test runs end to end, each planned by a documented command (a dry run here):
#: bench_study_wall times the shipped study itself (minutes), and the benchmarks summary needs it
DRY_RUN_ONLY = {"bench_study_wall": ("snakemake", "benchmarks"), "benchmarks": ("snakemake", "benchmarks")}
#: documented commands that start from another study's output (the docs say which): the files
#: that must exist first, relative to the study directory, made (empty) for the dry run
NEEDS = {
    # docs/refinement.md: Fig. 3d beside the paper study's (refinement.compare_with, relative
    # to the converged study's workdir; --directory stands in for that workdir)
    ("snakemake", "refinement_compare", "--configfile", "config/converged.yaml"):
        ["../results/tables/runs.parquet"],
    # docs/refinement.md: the admissible study's Fig. 3d, jagged | exact | exact + contact
    ("snakemake", "refinement_compare", "--configfile", "config/admissible.yaml"):
        ["../results/tables/runs.parquet"],
}
SCENE_FIGURE = re.compile(r"scene_figure_.+_(uncut|compare|trajectory|gap)")
#: rules run end to end by one test's own snakemake call (a config it writes, or a scenario it
#: makes) rather than by a study of STUDIES: rule -> (test file, test function, the target or
#: the rule name that the function's own source must name)
RUN_BY_TEST = {
    # only planned when a row, final state or mesh file is missing
    "rebuild": ("tests/test_robust_files.py", "test_deleted_intermediate_is_rebuilt", "rebuild"),
    # the contact convergence study on a tiny grid (bench_contact plans its bench_contact_point jobs)
    "bench_contact": ("tests/test_contact.py", "test_bench_contact_rule_runs_the_study", "bench_contact"),
    "bench_contact_point": ("tests/test_contact.py", "test_bench_contact_rule_runs_the_study", "bench_contact"),
}


# ----------------------------------------------------------------------------- commands

def _code_blocks(text):
    for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M):
        yield m.group(1), m.group(2)


def _lines(body):
    """Command lines of a block: continuations joined, comments and blank lines dropped."""
    joined = re.sub(r"\\\n\s*", " ", body)
    for line in joined.splitlines():
        try:
            words = shlex.split(line, comments=True)
        except ValueError:
            continue
        if words:
            yield line.strip(), words


def _simple_commands(words):
    """Split one line on && and ; into simple commands (argv lists), sudo dropped."""
    cmd = []
    for w in words + ["&&"]:
        if w in ("&&", ";", "||"):
            if cmd and cmd[0] not in SHELL_STATE:
                yield cmd[1:] if cmd[0] == "sudo" else cmd
            cmd = []
        else:
            cmd.append(w)


def documented_commands():
    """[(where, argv)] of every command in the docs' code blocks."""
    out = []
    for page in PAGES:
        for lang, body in _code_blocks(page.read_text()):
            if lang not in ("", "bash", "sh", "shell", "console"):
                continue
            for line, words in _lines(body):
                if lang == "" and words[0] not in PROGRAMS:
                    continue           # a layout or file tree, not a command
                for argv in _simple_commands(words):
                    out.append((f"{page.relative_to(ROOT)}: {line}", argv))
    return out


def snakemake_key(argv):
    """The distinct part of a snakemake command: targets and options, without the ones that do
    not change what is planned (cores, dry run, quiet, directory); placeholders replaced."""
    out, skip = [], 0
    it = iter(argv[1:])
    for w in it:
        if w in ("--cores", "-c", "-j", "--jobs", "--directory", "-d"):
            next(it, None)
        elif w in ("-n", "--dry-run") or re.fullmatch(r"(--cores|-c|-j|--jobs)=?\d+|-c\d+", w):
            continue
        elif w in ("--quiet", "-q"):
            skip = 1
        elif skip and w in ("all", "host", "progress", "reason", "rules"):
            continue
        else:
            skip = 0
            out.append(PLACEHOLDERS.get(w, w))
    return ("snakemake", *out)


def _snakemake_commands():
    seen = {}
    for where, argv in documented_commands():
        if argv[0] == "snakemake":
            seen.setdefault(snakemake_key(argv), where)
    return seen


def _ci_lines():
    return [ln for p in CI for ln in p.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def _ci_snakemake_keys(real_only=True):
    """snakemake commands CI runs (real runs only: no -n)."""
    keys = set()
    for ln in _ci_lines():
        try:
            words = shlex.split(ln.replace("$(", "(").replace('"$out"', "OUT"), comments=True)
        except ValueError:
            continue
        for argv in _simple_commands(words):
            if argv and argv[0] == "snakemake" and not (real_only and ("-n" in argv or "--dry-run" in argv)):
                keys.add(snakemake_key(argv))
    return keys


@lru_cache(maxsize=None)
def dry_run(key):
    """Rule -> job count of ``key`` (a snakemake_key) planned from scratch in an empty directory
    (once per distinct command)."""
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "study"
        study.mkdir()
        for need in NEEDS.get(key, []):
            (study / need).parent.mkdir(parents=True, exist_ok=True)
            (study / need).touch()
        argv = [SNAKEMAKE, *key[1:], "-n", "--quiet", "rules", "--directory", str(study)]
        p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"dry run of {' '.join(key)} failed:\n{(p.stdout + p.stderr)[-3000:]}"
    return {r: int(n) for r, n in re.findall(r"^(\w+)\s+(\d+)$", p.stdout, re.M) if r != "total"}


def test_every_documented_command_is_of_a_known_kind():
    unknown = [f"{where}  ({argv[0]})" for where, argv in documented_commands() if argv[0] not in PROGRAMS]
    assert not unknown, ("documented commands this guard does not know how to exercise (teach "
                         "tests/test_documented.py, and add a test that runs them):\n  " + "\n  ".join(unknown))
    missing = [f"{where}: {w}" for where, argv in documented_commands() for w in argv
               if w.endswith((".yaml", ".sh", ".py")) and not w.startswith("/") and "/" in w
               and not (ROOT / PLACEHOLDERS.get(w, w)).exists()]
    assert not missing, "documented commands name files that do not exist:\n  " + "\n  ".join(missing)


@pytest.mark.parametrize("key", sorted(_snakemake_commands()), ids=" ".join)
def test_documented_snakemake_command_dry_runs(key):
    where = _snakemake_commands()[key]
    if "--report" in key:
        # a report needs the finished study: CI makes the report of its tiny study
        reports = [k for k in _ci_snakemake_keys() if "--report" in k]
        assert reports, f"{where}: no CI line makes a report (tests/run_all.sh, after the tiny study)"
        return
    assert dry_run(key), f"{where}: plans nothing from scratch"


def _others():
    return [(where, argv) for where, argv in documented_commands() if argv[0] != "snakemake"]


@pytest.mark.parametrize("where,argv", _others(), ids=lambda v: " ".join(v) if isinstance(v, list) else "")
def test_documented_command_is_run_by_ci_or_a_test(where, argv):
    ci = "\n".join(_ci_lines())
    if argv[0] == "bash" or (argv[0].startswith("python") and not argv[1].startswith("-")):
        script = argv[1]
        assert (ROOT / script).exists(), f"{where}: {script} does not exist"
        assert re.search(rf"(^|\s){re.escape(script)}(\s|$)", ci, re.M), \
            f"{where}: CI (.ci/run, tests/run_all.sh) does not run {script}"
    elif argv[:3] in (["python", "-m", "pytest"], ["python3", "-m", "pytest"]):
        files = [a for a in argv[3:] if not a.startswith("-")]
        assert files and all((ROOT / f).exists() and f.startswith("tests/") for f in files), where
        assert re.search(r"pytest .*\btests\s*$", ci, re.M), "CI does not run pytest on tests/"
    elif argv[1] == "-m":
        module = argv[2]
        tests = "\n".join(p.read_text() for p in (ROOT / "tests").rglob("*.py"))
        assert re.search(rf"-m {re.escape(module)}\b", ci) or f'"-m", "{module}"' in tests, \
            f"{where}: neither CI nor a test runs `python -m {module}`"
    else:
        pytest.fail(f"{where}: no rule for {argv}")


# ----------------------------------------------------------------------------- config keys

def schema_keys():
    """Dotted paths of every key in the schema (``*`` for a named entry: a sweep, a scene)."""
    from umbrella.study import config as C

    schema = C.schema()

    def walk(node, path):
        for k, v in node.get("properties", {}).items():
            yield path + (k,)
            yield from walk(v, path + (k,))
        if isinstance(node.get("additionalProperties"), dict):
            yield from walk(node["additionalProperties"], path + ("*",))

    return [".".join(k) for k in walk(schema, ())]


def _code_text():
    wf = ROOT / "workflow"
    files = [ROOT / "Snakefile", *wf.rglob("*.py"), *wf.rglob("*.smk")]
    return "\n".join(p.read_text() for p in files)


def _test_text():
    files = [*(ROOT / "tests").rglob("*.py"), *(ROOT / "tests").rglob("*.sh"), ROOT / "config" / "test.yaml"]
    return "\n".join(p.read_text() for p in files)


def test_every_config_key_is_read_and_tested():
    code, tests = _code_text(), _test_text()
    word = lambda k, text: re.search(rf"\b{re.escape(k.rsplit('.', 1)[-1])}\b", text)  # noqa: E731
    unread = [k for k in schema_keys() if not word(k, code)]
    assert not unread, f"schema keys no workflow code reads (remove them, or read them): {unread}"
    # benchmarks.targets: read only by the benchmarks summary (DRY_RUN_ONLY)
    untested = [k for k in schema_keys() if not k.startswith("benchmarks.targets.") and not word(k, tests)]
    assert not untested, (f"schema keys no test or test config names (add a test that sets or checks "
                          f"each): {untested}")


# ----------------------------------------------------------------------------- rules

def _family(rule):
    m = SCENE_FIGURE.fullmatch(rule)
    return f"scene_figure_*_{m.group(1)}" if m else rule


def all_rules():
    rules = set()
    for cfg in sorted((ROOT / "config").glob("*.yaml")):
        with tempfile.TemporaryDirectory() as tmp:
            p = subprocess.run([SNAKEMAKE, "--list-rules", "--configfile", str(cfg), "--directory", tmp],
                               cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, f"--list-rules with {cfg.name} failed:\n{p.stderr[-2000:]}"
        rules |= {_family(r) for r in p.stdout.split()}
    return rules


def _study(test_file, name, tmp):
    """The snakemake_key of a test's own study: its config (written to ``tmp``) and targets."""
    spec = importlib.util.spec_from_file_location(Path(test_file).stem + "_studies", ROOT / test_file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = (ROOT / test_file).read_text()
    assert "SNAKEMAKE" in text and name in text, f"{test_file} does not run its study {name}"
    path = Path(tmp) / f"{Path(test_file).stem}_{name}.yaml"
    path.write_text(yaml.safe_dump(getattr(mod, name)))
    return ("snakemake", *getattr(mod, f"{name}_TARGETS", ()), "--configfile", str(path))


def test_every_rule_is_run_end_to_end_by_a_test(tmp_path):
    ci_key = ("snakemake", "--configfile", "config/test.yaml")
    assert ci_key in _ci_snakemake_keys(), "tests/run_all.sh no longer runs the tiny study config/test.yaml"
    assert "check_outputs.py" in "\n".join(_ci_lines()), "tests/run_all.sh no longer checks the tiny study"
    ran = {_family(r) for r in dry_run(ci_key)}
    for test_file, name in STUDIES.items():
        ran |= {_family(r) for r in dry_run(_study(test_file, name, tmp_path))}
    rules = all_rules() - {"all"}
    for rule, (test_file, func, names) in RUN_BY_TEST.items():
        text = (ROOT / test_file).read_text()
        m = re.search(rf"^def {func}\(.*?(?=^def |\Z)", text, re.S | re.M)
        assert m, f"RUN_BY_TEST: {test_file} has no test {func} (for rule {rule})"
        assert re.search(r"snakemake|SNAKEMAKE|_smk\(", m.group(0)) and names in m.group(0), \
            f"RUN_BY_TEST: {test_file}::{func} does not run snakemake for {names!r} (rule {rule})"
        assert rule in rules, f"RUN_BY_TEST lists {rule}, which is no rule of the workflow"
        ran.add(rule)
    uncovered = sorted(rules - ran - set(DRY_RUN_ONLY))
    assert not uncovered, (f"rules no test runs end to end: {uncovered}. Make config/test.yaml (CI's tiny "
                           "study) plan them, or give a test its own tiny study and list it in "
                           "tests/test_documented.py STUDIES")
    stale = sorted(r for r in DRY_RUN_ONLY if r in ran or r not in rules)
    assert not stale, f"DRY_RUN_ONLY lists rules that a study now runs or that no longer exist: {stale}"
    for rule, key in DRY_RUN_ONLY.items():
        assert key in _snakemake_commands(), f"DRY_RUN_ONLY: {' '.join(key)} is not a documented command"
        assert rule in dry_run(key), f"{rule}: not planned by {' '.join(key)}"
