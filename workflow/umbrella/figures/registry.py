"""The one registry of every figure the workflow writes: paper panels, scene figures, the
refinement figures and the benchmark figures.

An :class:`Entry` is one figure, or one family of figures drawn alike (a scene figure kind:
one figure per sweep that gives it).  It holds the figure's kind (:data:`KINDS`), its output
files (``{key: path}``, the keys its rule's outputs have), its report caption (relative to
``workflow/``; ``None``: not in the report), category, subcategory and labels, the target rule
that asks for it, and its draw function.  :func:`figures` expands the entries for a config
into the :class:`Figure` s its rules write.  What the rules and scripts ask of it:

* :func:`report_outputs` -- a figure rule's ``output:`` (paths wrapped in ``report(...)``
  with the entry's caption, category, subcategory and labels), for figures.smk, scenes.smk,
  refinement.smk and benchmarks.smk;
* :func:`files` -- the figure files a target rule asks for (``all``, ``benchmarks``);
* :func:`draw` -- the one way a figure is drawn: the entry's draw function, called as
  ``fn(out, *data, **options)`` with ``out`` the ``{key: path}`` of its files.

Paper panels stay :class:`~umbrella.figures.panels.Panel` entries of
:data:`~umbrella.figures.panels.PANELS` (their sweep role, inputs and params live there);
each is one entry here.  Adding a figure is one entry (here, or a ``Panel`` in ``PANELS``)
and its draw function: docs/extending.md.

Importing this module is cheap (no matplotlib or pandas: it runs at DAG time); draw
functions are named ``"module:function"`` and imported when a figure is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Callable

from umbrella.figures import panels as _panels
from umbrella.figures import scenes as _scenes
from umbrella.study.paths import RESULTS

KINDS = ("panel", "scene", "refinement", "benchmark")
#: where the benchmark and resolution-study figures live (beside their tables)
BENCHMARKS_DIR = f"{RESULTS}/benchmarks"
#: Fig. 3d of two studies side by side (rule refinement_compare)
COMPARE_DIR = f"{RESULTS}/figures/compare"


@dataclass(frozen=True)
class Entry:
    """One figure (or family of figures) of the registry.

    ``keys``: the output keys of its files (its rule's output names); ``label``: the report
    label naming the figure (``{label: name, "format": "PNG"}``), ``None``: no labels;
    ``target``: the target rule that asks for it (``None``: asked for by its rule's name);
    ``draw``: ``"module:function"``, called as ``function(out, *data, **options)``;
    ``expand(cfg)``: ``[(figure name, {key: path}, subcategory, asked)]`` of the figures
    its rules write for the config (``asked``: its target asks for it).
    """

    name: str
    kind: str
    keys: tuple
    draw: str
    expand: Callable
    caption: str | None = None
    category: str | None = None
    label: str | None = None
    target: str | None = None


@dataclass(frozen=True)
class Figure:
    """One figure a rule writes for a config: its entry, its name and files (``{key: path}``)."""

    name: str
    entry: Entry
    files: dict
    subcategory: str | None
    asked: bool

    def labels(self, key):
        """The report labels of its file ``key`` (``None`` where the entry has none)."""
        if self.entry.label is None:
            return None
        return {self.entry.label: self.name, "format": Path(self.files[key]).suffix[1:].upper()}


# ============================================================================ the entries


def _panel_entry(p):
    def expand(cfg):
        files = {ext: _panels.panel_file(p.name, ext) for ext in _panels.FORMATS}
        return [(p.name, files, p.subcategory, _panels.is_drawable(cfg, p))]

    return Entry(p.name, "panel", _panels.FORMATS, "umbrella.figures.panels:draw_panel", expand,
                 caption=p.caption, category=p.category, label="panel", target="all")


def scene_entry(kind):
    """The registry name of the scene figures of ``kind`` (one of scenes.KINDS)."""
    return f"scenes/{kind}"


def _scene_entry(kind):
    def expand(cfg):
        return [(f["name"], _scenes.figure_files(f), f["sweep"], True)
                for f in _scenes.scene_figures(cfg) if f["kind"] == kind]

    return Entry(scene_entry(kind), "scene", tuple(_scenes.figure_files(dict(name="", kind=kind))),
                 "umbrella.figures.scenes:draw_scene", expand, caption=f"report/scenes_{kind}.rst",
                 category="Scenes", label="figure", target="all")


def _one(name, path):
    """expand() of a figure every config has: one file, key ``figure``."""
    return lambda cfg: [(name, {"figure": path}, None, True)]


def compare_with_contact(cfg):
    """True when the contractile sweep's scene has contact: rule refinement_compare draws a third
    row (the paper's model | exact faces | exact faces + contact)."""
    sweep = cfg["figures"]["contractile"]
    return bool(sweep) and "contact" in cfg["scenes"][cfg["sweeps"][sweep]["scene"]].get("effects", [])


def _expand_compare(cfg):
    if not cfg["refinement"]["compare_with"]:
        return []
    stem = "fig3d_jagged_exact_contact" if compare_with_contact(cfg) else "fig3d_jagged_vs_exact"
    return [("compare/fig3d", {"figure": f"{COMPARE_DIR}/{stem}.png"}, None, True)]


def _benchmark(study, target="benchmarks", caption=True, path=None):
    name = f"benchmarks/{study}"
    return Entry(name, "benchmark", ("figure",), f"umbrella.figures.benchmarks:plot_{study}",
                 _one(name, path or f"{BENCHMARKS_DIR}/{study}.png"),
                 caption=f"report/benchmarks_{study}.rst" if caption else None,
                 category="Benchmarks" if caption else None, target=target)


_OTHERS = (
    *(_scene_entry(kind) for kind in _scenes.KINDS),
    Entry("benchmarks/refinement", "refinement", ("figure",), "umbrella.figures.refinement:draw_study",
          _one("benchmarks/refinement", f"{BENCHMARKS_DIR}/refinement.png"), target="benchmarks"),
    Entry("compare/fig3d", "refinement", ("figure",), "umbrella.figures.refinement:draw_compare",
          _expand_compare),
    _benchmark("accuracy"),
    _benchmark("resolution"),
    _benchmark("scaling"),
    _benchmark("contact", target="bench_contact", caption=False,
               path=f"{BENCHMARKS_DIR}/contact/convergence.png"),
)


def entries():
    """``{name: Entry}`` of every entry: one per panel of ``PANELS`` (read now, so a panel added
    there is one here), the scene figure kinds, the refinement and benchmark figures."""
    return {e.name: e for e in (*map(_panel_entry, _panels.PANELS.values()), *_OTHERS)}


def entry(name):
    """The entry ``name`` (a ValueError naming it and the accepted names otherwise)."""
    ents = entries()
    try:
        return ents[name]
    except KeyError:
        raise ValueError(f"unknown figure {name!r}; accepted: {', '.join(ents)}") from None


# ============================================================================ what the rules ask


def figures(cfg, kind=None, target=None):
    """Every figure the workflow's rules write for ``cfg`` (of ``kind``; with ``target``: only
    those that target rule asks for), in registry order."""
    out = []
    for e in entries().values():
        if (kind is None or e.kind == kind) and (target is None or e.target == target):
            out += [Figure(name, e, files, sub, asked) for name, files, sub, asked in e.expand(cfg)
                    if target is None or asked]
    return out


def figure(name, cfg):
    """The figure ``name`` of ``cfg`` (a panel, a scene figure ``<sweep>_<kind>``, or a
    refinement / benchmark entry's name)."""
    ents = entries()
    cands = [ents[name]] if name in ents else [e for e in ents.values() if e.kind == "scene"]
    for e in cands:
        for fname, files, sub, asked in e.expand(cfg):
            if fname == name:
                return Figure(fname, e, files, sub, asked)
    raise ValueError(f"no figure {name!r} for this config; accepted: "
                     f"{', '.join(f.name for f in figures(cfg))}")


def files(cfg, kind=None, target=None):
    """The files of :func:`figures` (``kind``, ``target`` as there)."""
    return [p for f in figures(cfg, kind, target) for p in f.files.values()]


def report_outputs(name, cfg, report):
    """``{key: output}`` of figure ``name``'s rule: each file wrapped in Snakemake's ``report``
    (passed in: the Snakefile's own) with the entry's caption (relative to the rule files in
    workflow/rules/), category, subcategory and labels, or the plain path where the entry has
    no caption."""
    fig = figure(name, cfg)
    e = fig.entry
    if e.caption is None:
        return dict(fig.files)
    return {k: report(p, caption=f"../{e.caption}", category=e.category, subcategory=fig.subcategory,
                      labels=fig.labels(k)) for k, p in fig.files.items()}


def markdown_table():
    """docs/outputs.md's table of the registry: one row per entry, the panels in one (so a new
    panel leaves it as it is; a test checks they agree)."""
    lines = ["| figure | kind | files (keys) | report: category, caption | asked for by | drawn by |",
             "|---|---|---|---|---|---|"]
    p = _panel_entry(next(iter(_panels.PANELS.values())))
    lines.append(f"| each `Panel` of `PANELS` (`fig2a`, ...: its name) | panel | {', '.join(p.keys)} | its "
                 f"`category` (`subcategory`), `workflow/report/<name>.rst` | `all` (when its sweep is set) | "
                 f"`{p.draw.replace(':', '.')}` |")
    for e in entries().values():
        if e.kind == "panel":
            continue
        rep = f"{e.category}, `workflow/{e.caption}`" if e.caption else "not in the report"
        lines.append(f"| `{e.name}` | {e.kind} | {', '.join(e.keys)} | {rep} | "
                     f"{f'`{e.target}`' if e.target else 'its rule'} | `{e.draw.replace(':', '.')}` |")
    return "\n".join(lines)


def _output(out, key, name):
    try:
        return out[key] if isinstance(out, dict) else getattr(out, key)
    except (KeyError, AttributeError):
        raise ValueError(f"figure {name!r}: no output {key!r} given (it writes "
                         f"{', '.join(entry(name).keys)})") from None


def draw_function(name):
    """The draw function of entry ``name`` (imported now)."""
    module, func = entry(name).draw.split(":")
    return getattr(import_module(module), func)


def draw(name, out, *data, **options):
    """Draw figure entry ``name`` into its files: ``out`` maps each of the entry's output keys to
    a path (a dict, or a rule's ``snakemake.output``); ``data`` and ``options`` go on to the
    entry's draw function."""
    files = {k: _output(out, k, name) for k in entry(name).keys}
    return draw_function(name)(files, *data, **options)
