"""Every figure of the workflow, drawn from the pipeline's tables.

:mod:`.registry` is the one list of them: every figure the workflow writes (paper panels,
scene figures, the refinement and benchmark figures) is one entry there, with its files,
report place and draw function; the rules take their outputs from it and every figure is
drawn through its ``draw``.  The paper panels' modules, top to bottom:

:mod:`.panels`
    The registry: one :class:`~.panels.Panel` per panel (its sweep role,
    report place, the runs and tables it reads, its draw function) and what
    the rules ask of it (:func:`figure_files`, :func:`panel_inputs`,
    :func:`panel_params`, :func:`render_panel`).  Cheap to import (DAG time).
:mod:`.data`
    Which run keys a panel reads (pure functions of the config), their file
    names, and loading / selecting run rows, meshes and final positions.
:mod:`.draw`
    Figure functions (``fig_*``): DataFrames / arrays in, a matplotlib Figure
    out; colour maps and ranges per quantity (``QUANTITIES``).

Beside them: :mod:`.scenes` (scene figures), :mod:`.refinement` (the resolution study's
figures) and :mod:`.benchmarks` (the benchmarks' figures).

The names of :mod:`.draw` are available here too, imported (with matplotlib)
on first use, so ``from umbrella import figures`` stays cheap.
"""

from __future__ import annotations

from pathlib import Path

from umbrella.figures.data import (  # noqa: F401
    PanelData, align, bisector_side, cut_edge_lines, grid_keys, grid_table, main_p, mesh_files,
    mesh_stem, mesh_xyz, positions_files, project, rows_for, run_key, select_runs, series_keys,
    sweep_keys, sweep_of, sweep_summary
)
from umbrella.figures.panels import (  # noqa: F401
    FORMATS, PANELS, TABLES, Panel, drawable_panels, figure_files, panel, panel_file, panel_inputs,
    panel_params, render_panel
)


_SUBMODULES = {p.stem for p in Path(__file__).parent.glob("*.py")} - {"draw"}


def __getattr__(name):
    """Names of :mod:`.draw` (figure functions, ``QUANTITIES``, ``save``, ...), loaded lazily.
    A submodule not imported yet (``from umbrella.figures import scenes``) is left to the import
    system, which asks here first: it must not load matplotlib."""
    if name.startswith("__") or name in _SUBMODULES:
        raise AttributeError(name)
    import umbrella.figures.draw as draw  # a static import: matplotlib only now

    if name == "draw":
        return draw
    try:
        return getattr(draw, name)
    except AttributeError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
