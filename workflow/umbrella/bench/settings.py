"""The benchmarks' settings: the schema's `benchmarks` defaults under a config's.

Read by the Snakefile (workflow/rules/benchmarks.smk) while it parses, so this
module imports only the standard library and :mod:`umbrella.study.config`: not
numpy, pandas or the solvers, which :mod:`umbrella.bench.report` (the gathering and
report, which re-exports these names) needs and which cost ~0.6 s CPU per
Snakemake invocation, dry runs included.
"""

from __future__ import annotations

import copy

from umbrella.study.config import _deep_update


# ----------------------------------------------------------------------------- configuration

def _schema_defaults():
    """The `benchmarks` section's defaults: the schema is their one place
    (``workflow/schemas/config.schema.yaml``, section ``benchmarks``)."""
    from umbrella.study.config import fill_defaults, schema

    sch = schema()
    return fill_defaults({}, sch["properties"]["benchmarks"], sch)


#: the `benchmarks` target's settings when a config does not set them (from the schema;
#: times are CPU seconds of one thread; caps bound each slow solver's run)
DEFAULTS = _schema_defaults()


def bench_config(cfg):
    """``config['benchmarks']`` laid over :data:`DEFAULTS` (a study config may omit it)."""
    b = copy.deepcopy(DEFAULTS)
    _deep_update(b, (cfg or {}).get("benchmarks") or {})
    if b["accuracy"]["points_per_surface"] is None:
        b["accuracy"]["points_per_surface"] = int((cfg or {}).get("mesh", {}).get("points_per_surface", 2000))
    for study in ("resolution", "scaling"):
        if b[study]["problem"] not in b["problems"]:
            raise ValueError(f"benchmarks.{study}.problem: unknown problem {b[study]['problem']!r}; "
                             f"accepted: {', '.join(b['problems'])}")
    return b


def angle_str(a):
    """Path spelling of a cut angle (as :func:`umbrella.study.config.fmt`)."""
    from umbrella.study.config import fmt

    return fmt(a)
